"""Library-backed solvers of the allocation QP: the references for the native ``qp``.

Every allocator here solves the problem form of design section 6,

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi,

with ``W_v = diag(output_weights)``, ``W_u = diag(weights)``, ``eps = epsilon`` and
``u_p = u_pref`` when ``use_preference`` is set (zero otherwise).  As a QP in ``u``,

    minimise 1/2 u^T P u + q^T u,   P = 2 (B^T W_v^2 B + eps W_u^2),
                                    q = -2 (B^T W_v^2 nu + eps W_u^2 u_p)

(:func:`qp_matrices`).  ``P``'s condition number is ~1/eps along the null space of ``B``;
active-set solvers do not mind, but interior-point and ADMM solvers lose accuracy there,
so those get the equivalent least-squares form (auxiliary ``z = W_v (B u - nu)``).

Registered names (each only when its library imports):

``qp-osqp``
    OSQP directly, on the least-squares form: one solver per input count, set up once with
    a fixed sparse pattern and updated in place with ``update(q=, l=, u=, Px=, Ax=)`` on
    every call; warm-started, ``eps_abs = eps_rel = 1e-10``, solution polishing on.
``qp-<name>``
    every backend in ``qpsolvers.available_solvers`` except ``osqp`` (covered above), e.g.
    ``qp-daqp``, ``qp-quadprog`` (dense: ``solve_qp`` with ``P``, ``q``), ``qp-clarabel``,
    ``qp-highs``, ``qp-scs`` (sparse: ``solve_ls`` with the lifted least-squares form),
    at tight tolerances.  Only the finite bounds are passed, as rows of ``G u <= h``; an
    infinite bound is simply no constraint.  ``qp-highs`` and ``qp-scs`` reach only ~1e-5:
    they are registered, not used as references.
``qp-cvxpy``
    a parameterised (DPP) CVXPY problem, compiled once per input count and pattern of finite
    bounds, solved by CLARABEL at tight tolerance (OSQP if it stalls; ``cvxpy_solver``).
    The objective is kept in least-squares form, ``||A u - b||^2 + ||r * u - c||^2`` with
    parameters ``A = W_v B``, ``b = W_v nu``, ``r = sqrt(eps) w_u``, ``c = r * u_p``, and
    the bounds are parameters ``u[i] >= lo[i]``, ``u[i] <= hi[i]`` for the finite entries
    only, so infinite bounds never reach the solver (no large stand-in values).

Results follow the native ``qp``'s rules (``alloc.allocators.kernel``), so that the
comparison is fair:

* the solution is projected onto ``[lo, hi]`` (a solver's feasibility tolerance can leave
  it a hair outside) and the status is ``AT_BOUND`` when some
  ``|u_i - lo_i|`` or ``|u_i - hi_i|`` is at most ``1e-9 (1 + |u_i|)``, ``OK`` otherwise;
* bounds that cannot be met are sanitised first, as the native solver does: a NaN bound is
  no bound, and an empty interval ``lo_i > hi_i`` holds ``u_i`` at its midpoint (at its
  finite end if the midpoint is not finite); the rest is solved, status ``FALLBACK``;
* non-finite ``B`` or ``nu`` (or ``u_pref`` when used): status ``NONFINITE`` and
  ``u_i = clip(0, lo_i, hi_i)`` (``0`` where ``lo_i > hi_i``), the native rule;
* a solver failure: status ``FALLBACK`` and ``u = clip(u_p, lo, hi)`` on the sanitised
  bounds (``u_p = 0`` without the preference).

``u`` is never NaN.

These run in the simulator's Python loop (``kernel_id = None``): they are references and
comparisons, not meant for long runs.
"""

from __future__ import annotations

import math
import warnings
from abc import abstractmethod
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as _sp

from .base import (
    AT_BOUND,
    FALLBACK,
    NONFINITE,
    OK,
    AllocationProblem,
    AllocationResult,
    Allocator,
    register,
)

__all__ = ["QPAllocator", "OSQPAllocator", "QpsolversAllocator", "CvxpyAllocator",
           "qp_matrices", "sanitise_bounds", "fallback_point", "bound_status", "BACKENDS",
           "BOUND_TOL", "SOLVER_TOLERANCES"]

BOUND_TOL = 1e-9
"""A bound counts as active when ``|u_i - bound_i| <= BOUND_TOL * (1 + |u_i|)``."""

BACKENDS: dict[str, str] = {}
"""Registered name -> library of every backend whose import succeeded."""

_CLARABEL_TIGHT: dict[str, Any] = {
    "tol_gap_abs": 1e-14, "tol_gap_rel": 1e-14, "tol_feas": 1e-14, "tol_ktratio": 1e-10,
    # the default static regularisation (1e-8) sits above the smallest curvature
    # 2 eps w_u^2 and alone leaves errors of ~1e-6
    "static_regularization_constant": 1e-14, "max_iter": 200,
}

SOLVER_TOLERANCES: dict[str, dict[str, Any] | tuple[dict[str, Any], ...]] = {
    "daqp": {"primal_tol": 1e-12, "dual_tol": 1e-12},
    "quadprog": {},
    "clarabel": (_CLARABEL_TIGHT,
                 {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10,
                  "static_regularization_constant": 1e-14, "max_iter": 200}),
    "highs": {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    "scs": {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 100_000},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "qpalm": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "ecos": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
    "cvxopt": {"abstol": 1e-12, "reltol": 1e-12, "feastol": 1e-12},
}
"""Keyword arguments that tighten each qpsolvers backend (unknown backends get none); a
tuple is a sequence of settings tried in turn until the backend reports a solution."""

_SCALED = frozenset({"clarabel"})
"""Backends given the least-squares data scaled by ``1 / max |R|`` (same minimiser): the
interior-point tolerances are partly absolute.  HiGHS and SCS do worse scaled."""


# --- shared pieces --------------------------------------------------------------------------

def _vector(values, n: int, default: float = 1.0) -> np.ndarray:
    """The first ``n`` entries of an option list, padded with ``default``."""
    v = np.full(n, default)
    vals = np.atleast_1d(np.asarray(values if values is not None else [], dtype=float))[:n]
    v[:len(vals)] = vals
    return v


def qp_matrices(B: np.ndarray, nu: np.ndarray, u_p: np.ndarray, wv: np.ndarray,
                wu: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``P`` and ``q`` of the QP ``1/2 u^T P u + q^T u`` of the problem form.

    Parameters
    ----------
    B : ndarray, shape (2, n)
        Effectiveness.
    nu : ndarray, shape (2,)
        Virtual command.
    u_p : ndarray, shape (n,)
        Preferred input (zeros when the preference is not used).
    wv, wu : ndarray
        Diagonals of ``W_v`` (2) and ``W_u`` (n).
    eps : float
        Weight of the preference term.

    Returns
    -------
    P : ndarray, shape (n, n)
        ``2 (B^T W_v^2 B + eps W_u^2)``, exactly symmetric.
    q : ndarray, shape (n,)
        ``-2 (B^T W_v^2 nu + eps W_u^2 u_p)``.
    """
    WB = B * (wv * wv)[:, None]
    P = B.T @ WB
    P += P.T  # 2 B^T W_v^2 B, exactly symmetric
    d = (2.0 * eps) * (wu * wu)
    P += np.diag(d)
    q = -2.0 * (WB.T @ nu) - d * u_p
    return P, q


def sanitise_bounds(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The native solver's bound sanitising; returns ``(lo, hi, changed)``.

    A NaN bound becomes infinite (no bound); an empty interval ``lo_i > hi_i`` becomes the
    point ``(lo_i + hi_i) / 2`` (its finite end when the midpoint is not finite).
    """
    lo = np.array(lo, dtype=float)
    hi = np.array(hi, dtype=float)
    if (lo <= hi).all():  # the usual case (false for NaN too)
        return lo, hi, False
    bad = bool(np.any(np.isnan(lo)) or np.any(np.isnan(hi)))
    lo[np.isnan(lo)] = -np.inf
    hi[np.isnan(hi)] = np.inf
    empty = lo > hi
    if empty.any():
        bad = True
        with np.errstate(invalid="ignore", over="ignore"):
            m = 0.5 * (lo + hi)
        m = np.where(np.isfinite(m), m, np.where(np.isfinite(lo), lo, hi))
        lo = np.where(empty, m, lo)
        hi = np.where(empty, m, hi)
    return lo, hi, bad


def fallback_point(lo: np.ndarray, hi: np.ndarray, u_p: np.ndarray | None = None) -> np.ndarray:
    """``u_p`` (or 0) clipped to ``[lo, hi]`` per component; 0 where ``lo_i > hi_i``.

    Non-finite entries of ``u_p`` and NaN bounds are ignored.  Always finite.
    """
    n = len(lo)
    u0 = np.zeros(n) if u_p is None else np.where(np.isfinite(u_p), u_p, 0.0)
    a = np.where(np.isnan(lo), -np.inf, lo)
    b = np.where(np.isnan(hi), np.inf, hi)
    u = np.where(a <= b, np.clip(u0, a, np.maximum(a, b)), 0.0)
    return np.where(np.isfinite(u), u, 0.0)


def bound_status(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """``AT_BOUND`` when a bound is active within ``BOUND_TOL (1 + |u_i|)``, else ``OK``."""
    for x, a, b in zip(u.tolist(), lo.tolist(), hi.tolist(), strict=True):
        tol = BOUND_TOL * (1.0 + abs(x))
        if abs(x - a) <= tol or abs(x - b) <= tol:
            return AT_BOUND
    return OK


class QPAllocator(Allocator):
    """Base of the library-backed allocators: input checks, QP data, result rules.

    Subclasses implement :meth:`solve`, which gets the checked problem and returns ``u``
    (or ``None`` on failure); everything else -- options, weights, the fallback, the
    projection onto the bounds and the status -- is common, and is the native ``qp``'s
    contract.

    Options (the scenario's ``[allocator]`` table): ``epsilon`` (1e-6), ``weights``
    (``W_u``, ones), ``output_weights`` (``W_v``, ones), ``use_preference`` (False).
    """

    loops: ClassVar[tuple[str, ...]] = ("fl3", "gait", "fl4")
    kernel_id: ClassVar[int | None] = None
    honours_limits: ClassVar[bool] = True  # the bounded problem, solved to tolerance
    library: ClassVar[str] = ""

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        self.epsilon = float(o.get("epsilon", 1e-6))
        self.use_preference = bool(o.get("use_preference", False))
        self._weights = o.get("weights", [1.0, 1.0, 1.0])
        self._output_weights = o.get("output_weights", [1.0, 1.0])
        self.failures = 0
        self._w: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def weights(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Diagonals ``(w_v, w_u)`` of ``W_v`` and ``W_u`` for ``n`` inputs."""
        w = self._w.get(n)
        if w is None:
            w = self._w[n] = (_vector(self._output_weights, 2), _vector(self._weights, n))
        return w

    def preference(self, problem: AllocationProblem) -> np.ndarray:
        """``u_p``: the loop's preference when ``use_preference``, zeros otherwise."""
        if self.use_preference:
            return np.asarray(problem.u_pref, dtype=float)
        return np.zeros(problem.n)

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        """Solve ``problem`` through the backend, under the rules of the module docstring.

        Parameters
        ----------
        problem : AllocationProblem

        Returns
        -------
        AllocationResult
            Finite ``u`` always; status ``OK``, ``AT_BOUND``, ``FALLBACK`` or ``NONFINITE``.
        """
        B = np.asarray(problem.B, dtype=float)
        nu = np.asarray(problem.nu, dtype=float)
        lo_in = np.asarray(problem.lo, dtype=float)
        hi_in = np.asarray(problem.hi, dtype=float)
        u_p = self.preference(problem)
        if not (np.isfinite(B).all() and np.isfinite(nu).all() and np.isfinite(u_p).all()):
            return AllocationResult(fallback_point(lo_in, hi_in), NONFINITE)
        lo, hi, bad = sanitise_bounds(lo_in, hi_in)
        wv, wu = self.weights(B.shape[1])
        try:
            u = self.solve(B, nu, lo, hi, u_p, wv, wu, self.epsilon)
        except Exception:  # a backend's failure is a status, never an exception in the loop
            u = None
        if u is None or np.shape(u) != lo.shape or not np.all(np.isfinite(u)):
            self.failures += 1
            return AllocationResult(fallback_point(lo, hi, u_p), FALLBACK)
        u = np.clip(np.asarray(u, dtype=float), lo, hi)
        return AllocationResult(u, FALLBACK if bad else bound_status(u, lo, hi))

    @abstractmethod
    def solve(self, B: np.ndarray, nu: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              u_p: np.ndarray, wv: np.ndarray, wu: np.ndarray,
              eps: float) -> np.ndarray | None:
        """Solve one checked problem (finite data, ``lo <= hi``); ``None`` on failure."""


def _finite_bound_rows(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray | None,
                                                                 np.ndarray | None]:
    """``G u <= h`` holding only the finite bounds (``None``, ``None`` if there are none)."""
    rows, h = [], []
    for i, (a, b) in enumerate(zip(lo.tolist(), hi.tolist(), strict=True)):
        if a > -math.inf:
            rows.append((i, -1.0))
            h.append(-a)
        if b < math.inf:
            rows.append((i, 1.0))
            h.append(b)
    if not rows:
        return None, None
    G = np.zeros((len(rows), len(lo)))
    for k, (i, sign) in enumerate(rows):
        G[k, i] = sign
    return G, np.array(h)


# --- OSQP, used directly ---------------------------------------------------------------------

try:
    import osqp as _osqp
except ImportError:  # pragma: no cover - osqp is a declared dependency
    _osqp = None


def _raise_if_interrupted(res) -> None:
    """OSQP installs its own SIGINT handler for the length of a solve and reports a Ctrl-C
    as the status OSQP_SIGINT instead of letting Python see it (a documented behaviour of
    its interrupt listener); without this the interrupt would be lost and the run go on."""
    if res.info.status_val == _osqp.SolverStatus.OSQP_SIGINT:
        raise KeyboardInterrupt


if _osqp is not None:

    @register("qp-osqp")
    class OSQPAllocator(QPAllocator):
        """The problem form through OSQP, set up once per input count, updated per call.

        OSQP gets the problem in its sparse least-squares form, over ``x = (u, z)`` with
        ``z = W_v (B u - nu)`` (the form OSQP's documentation recommends for least squares):

            minimise  ||z||^2 + eps ||W_u (u - u_p)||^2
            subject to  W_v B u - z = W_v nu,   lo <= u <= hi,

        i.e. ``P = diag(2 eps w_u^2, 2, 2)``, ``A = [[W_v B, -I], [I, 0]]``.  Written as
        ``P = 2 (B^T W_v^2 B + eps W_u^2)`` in ``u`` alone, the QP's Hessian has a
        condition number of ~1/eps along the null space of ``B``, where ADMM's
        termination criteria leave errors of ~1e-3; here the equality rows are always
        active, so solution polishing (an exact KKT solve on the detected active set) always
        runs.  The sparse pattern is fixed at setup; each call updates ``q``, ``l``, ``u``,
        ``Px`` and ``Ax``, warm-starts from the previous solution and solves with
        ``eps_abs = eps_rel = 1e-10``; if ADMM stalls, once more from a cold start at 1e-8
        without over-relaxation, accepted only when polishing succeeds.  Infinite bounds
        are passed as they are (OSQP maps them to its ``OSQP_INFTY``).  Otherwise the call
        counts as a failure.

        Extra option: ``osqp_settings`` (dict) overrides the settings.
        """

        description = "bounded QP through OSQP (sparse, warm-started, polished), Python loop"
        library = "osqp"
        settings: ClassVar[dict[str, Any]] = {
            "eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True,
            "warm_starting": True, "max_iter": 20_000, "verbose": False,
            "eps_prim_inf": 1e-12, "eps_dual_inf": 1e-12,
            # ADMM's and polishing's regularisations must sit well below the smallest
            # curvature 2 eps w_u^2 (down to ~1e-8 here); OSQP's defaults (sigma = delta =
            # 1e-6) leave errors of 1e-6 .. 1e-4 or stall ADMM until max_iter
            "sigma": 1e-12, "delta": 1e-12, "polish_refine_iter": 50,
        }
        retry_tolerance: ClassVar[float] = 1e-8

        def __init__(self, **options):
            super().__init__(**options)
            self._settings = {**self.settings, **dict(self.options.get("osqp_settings", {}))}
            self._solvers: dict[int, Any] = {}

        def reset(self) -> None:
            self._solvers.clear()

        @staticmethod
        def _pattern(n: int) -> tuple[_sp.csc_matrix, np.ndarray]:
            """``A``'s fixed pattern (values of ones) and, per ``B`` entry, its data index."""
            m = 2 + n
            rows = [i for j in range(n) for i in (0, 1)] + [0, 1] + list(range(2, m))
            cols = [j for j in range(n) for _ in (0, 1)] + [n, n + 1] + list(range(n))
            A = _sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, n + 2))
            A.sort_indices()
            # data index of B[i, j] (column j, row i) in CSC order
            idx = np.empty((2, n), dtype=np.int64)
            for j in range(n):
                start = A.indptr[j]
                for k in range(start, A.indptr[j + 1]):
                    if A.indices[k] < 2:
                        idx[A.indices[k], j] = k
            return A, idx

        def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
            n = B.shape[1]
            Px = np.full(n + 2, 2.0)
            Px[:n] = (2.0 * eps) * (wu * wu)
            q = np.zeros(n + 2)
            q[:n] = -Px[:n] * u_p
            lo_x = np.empty(n + 2)
            hi_x = np.empty(n + 2)
            lo_x[:2] = hi_x[:2] = wv * nu
            lo_x[2:] = lo
            hi_x[2:] = hi
            entry = self._solvers.get(n)
            if entry is None:
                A, idx = self._pattern(n)
                A.data[:] = 0.0
                A.data[idx] = wv[:, None] * B
                for k in range(n, n + 2):  # the -I of z, then the I of the bound rows
                    A.data[A.indptr[k]:A.indptr[k + 1]] = -1.0
                for j in range(n):
                    A.data[A.indptr[j + 1] - 1] = 1.0
                Ax = A.data.copy()
                s = _osqp.OSQP()
                s.setup(_sp.diags(Px, format="csc"), q, A, lo_x, hi_x, **self._settings)
                self._solvers[n] = entry = (s, idx, Ax)
            else:
                s, idx, Ax = entry
                Ax[idx] = wv[:, None] * B
                s.update(q=q, l=lo_x, u=hi_x, Px=Px, Ax=Ax)
            res = s.solve(raise_error=False)
            _raise_if_interrupted(res)
            if res.info.status_val != _osqp.SolverStatus.OSQP_SOLVED:
                # ADMM stalled short of 1e-10 (curvature ratios reach ~1e11 with eps = 1e-6
                # and small weights): once more from a cold start with a looser ADMM
                # tolerance, accepted only if OSQP's polishing (the exact KKT solve on the
                # detected active set) succeeds -- that, not ADMM, gives the accuracy
                # and without over-relaxation (alpha = 1), which un-stalls the cases seen
                s.update_settings(eps_abs=self.retry_tolerance, eps_rel=self.retry_tolerance,
                                  alpha=1.0)
                s.warm_start(x=np.zeros(n + 2), y=np.zeros(n + 2))
                res = s.solve(raise_error=False)
                _raise_if_interrupted(res)
                s.update_settings(eps_abs=self._settings["eps_abs"],
                                  eps_rel=self._settings["eps_rel"],
                                  alpha=self._settings.get("alpha", 1.6))
                if (res.info.status_val != _osqp.SolverStatus.OSQP_SOLVED
                        or res.info.status_polish != 1):
                    return None
            return np.array(res.x[:n], dtype=float)

    BACKENDS["qp-osqp"] = "osqp"
else:  # pragma: no cover
    OSQPAllocator = None  # type: ignore[assignment,misc]


# --- every qpsolvers backend -------------------------------------------------------------------

try:
    import qpsolvers as _qpsolvers
except ImportError:  # pragma: no cover - qpsolvers is a declared dependency
    _qpsolvers = None


class QpsolversAllocator(QPAllocator):
    """The problem form through one :mod:`qpsolvers` backend (``solver`` class attribute).

    Dense backends (``qpsolvers.dense_solvers``: daqp, quadprog) get the QP itself,
    ``solve_qp(P, q, G, h)`` with ``P = 2 (B^T W_v^2 B + eps W_u^2)``.  Sparse backends
    (interior-point and first-order: clarabel, highs, scs, ...) get the least-squares form
    ``solve_ls(R, s, G, h, sparse_conversion=True)`` with ``R = [W_v B; sqrt(eps) W_u]``,
    ``s = [W_v nu; sqrt(eps) W_u u_p]`` (for clarabel both scaled by ``1 / max |R|``),
    which qpsolvers lifts to ``y = R u``: measured on
    FL3 problems with eps = 1e-6, clarabel given ``P`` directly misses the minimiser by up
    to 1e-1 (the Hessian's condition number is ~1/eps) or fails, and by ~1e-8 given the
    lifted form.  The finite bounds are rows of ``G u <= h`` (infinite ones are left out,
    so no backend sees an infinite or a stand-in value).  Tolerances from
    :data:`SOLVER_TOLERANCES` (tried in turn), replaced by the option ``solver_settings``
    (dict).
    """

    solver: ClassVar[str] = ""
    library = "qpsolvers"

    def __init__(self, **options):
        super().__init__(**options)
        user = self.options.get("solver_settings")
        tol = SOLVER_TOLERANCES.get(self.solver, {})
        self._attempts = ((dict(user),) if user is not None
                          else tol if isinstance(tol, tuple) else (tol,))
        self.lifted = self.solver not in _qpsolvers.dense_solvers

    def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
        G, h = _finite_bound_rows(lo, hi)
        if not self.lifted:
            P, q = qp_matrices(B, nu, u_p, wv, wu, eps)
        else:
            r = math.sqrt(eps) * np.abs(wu)
            R = np.vstack([wv[:, None] * B, np.diag(r)])
            s = np.concatenate([wv * nu, r * u_p])
            if self.solver in _SCALED:
                k = 1.0 / max(float(np.max(np.abs(R))), 1e-300)
                R, s = k * R, k * s
            R = _sp.csc_matrix(R)
            G = None if G is None else _sp.csc_matrix(G)
        for kwargs in self._attempts:
            if not self.lifted:
                x = _qpsolvers.solve_qp(P, q, G, h, solver=self.solver, verbose=False,
                                        **kwargs)
            else:
                x = _qpsolvers.solve_ls(R, s, G, h, solver=self.solver, verbose=False,
                                        sparse_conversion=True, **kwargs)
            if x is not None:
                return np.asarray(x, dtype=float)
        return None


def _register_qpsolvers() -> None:
    for backend in sorted(_qpsolvers.available_solvers):
        if backend == "osqp":  # qp-osqp drives OSQP directly
            continue
        name = f"qp-{backend}"
        cls = type(f"Qpsolvers_{backend}", (QpsolversAllocator,), {
            "__doc__": f"The bounded QP through qpsolvers' {backend!r} backend.",
            "solver": backend,
            "description": f"bounded QP through qpsolvers/{backend}, Python loop",
            "__module__": __name__,
        })
        register(name)(cls)
        BACKENDS[name] = f"qpsolvers/{backend}"


if _qpsolvers is not None:
    _register_qpsolvers()


# --- CVXPY ---------------------------------------------------------------------------------------

try:
    import cvxpy as _cp
except ImportError:  # pragma: no cover - cvxpy is a declared dependency
    _cp = None


class _CvxpyModel:
    """One compiled DPP problem: ``n`` inputs, finite bounds at fixed positions."""

    def __init__(self, n: int, lo_idx: tuple[int, ...], hi_idx: tuple[int, ...]):
        self.u = _cp.Variable(n)
        self.A = _cp.Parameter((2, n))
        self.b = _cp.Parameter(2)
        self.r = _cp.Parameter(n, nonneg=True)
        self.c = _cp.Parameter(n)
        self.lo_idx, self.hi_idx = list(lo_idx), list(hi_idx)
        self.lo = _cp.Parameter(len(lo_idx)) if lo_idx else None
        self.hi = _cp.Parameter(len(hi_idx)) if hi_idx else None
        cons = []
        if self.lo is not None:
            cons.append(self.u[self.lo_idx] >= self.lo)
        if self.hi is not None:
            cons.append(self.u[self.hi_idx] <= self.hi)
        obj = (_cp.sum_squares(self.A @ self.u - self.b)
               + _cp.sum_squares(_cp.multiply(self.r, self.u) - self.c))
        self.problem = _cp.Problem(_cp.Minimize(obj), cons)
        assert self.problem.is_dpp()


_CVXPY_MODELS: dict[tuple, _CvxpyModel] = {}

if _cp is not None:

    @register("qp-cvxpy")
    class CvxpyAllocator(QPAllocator):
        """The problem form as a parameterised CVXPY problem (DPP, compiled once).

        One model per input count and pattern of finite bounds (a few in a run, shared by
        every instance);
        parameters ``A = W_v B``, ``b = W_v nu``, ``r = sqrt(eps) w_u``, ``c = r u_p`` and
        the finite bounds.  Solved by CLARABEL (``tol_gap_abs = tol_gap_rel = tol_feas =
        1e-14``; if that stalls, by OSQP, then by CLARABEL at 1e-10: :attr:`attempts`).
        Options: ``cvxpy_solver`` (a name in ``cvxpy.installed_solvers()``: only that
        solver) and ``cvxpy_settings`` (dict of its keyword arguments, replacing the
        defaults).  Costs about a millisecond a call.
        """

        description = "bounded QP as a DPP CVXPY problem (CLARABEL), Python loop, slow"
        library = "cvxpy"
        #: (solver, settings) tried in turn until one reports optimal.  CLARABEL at its
        #: tightest can stop on "insufficient progress" or hit its iteration limit (rare
        #: narrow intervals); cvxpy's OSQP (polished) then takes over, and CLARABEL at
        #: 1e-10 (accurate to ~1e-6 on the worst-conditioned) comes last.
        attempts: ClassVar[tuple[tuple[str, dict[str, Any]], ...]] = (
            ("CLARABEL", _CLARABEL_TIGHT),
            ("OSQP", {"eps_abs": 1e-10, "eps_rel": 1e-10, "sigma": 1e-12, "delta": 1e-12,
                      "polish_refine_iter": 50, "max_iter": 20_000}),
            ("CLARABEL", {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10,
                          "max_iter": 200}),
        )

        def __init__(self, **options):
            super().__init__(**options)
            solver = self.options.get("cvxpy_solver")
            user = self.options.get("cvxpy_settings")
            if solver is None and user is None:
                self._attempts = self.attempts
            else:
                solver = str(solver or "CLARABEL").upper()
                defaults = [kw for name, kw in self.attempts if name == solver][:1] or [{}]
                self._attempts = ((solver, dict(user) if user is not None else defaults[0]),)

        @staticmethod
        def _model(n: int, lo: np.ndarray, hi: np.ndarray) -> _CvxpyModel:
            """The compiled model for this shape (shared by all instances: the weights are
            parameters too, so a model holds no state but the solver's warm start)."""
            key = (n, tuple(int(i) for i in np.flatnonzero(np.isfinite(lo))),
                   tuple(int(i) for i in np.flatnonzero(np.isfinite(hi))))
            m = _CVXPY_MODELS.get(key)
            if m is None:
                m = _CVXPY_MODELS[key] = _CvxpyModel(*key)
            return m

        def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
            n = B.shape[1]
            m = self._model(n, lo, hi)
            A = wv[:, None] * B
            r = math.sqrt(eps) * np.abs(wu)
            # scale the objective to O(1) (same minimiser): interior-point tolerances are
            # partly absolute, and FL problems range from |B| ~ 1e-3 (gait) to ~10
            k = 1.0 / max(float(np.max(np.abs(A))), float(np.max(r)), 1e-300)
            m.A.value = k * A
            m.b.value = k * (wv * nu)
            m.r.value = k * r
            m.c.value = k * (r * u_p)
            if m.lo is not None:
                m.lo.value = lo[m.lo_idx]
            if m.hi is not None:
                m.hi.value = hi[m.hi_idx]
            for solver, kwargs in self._attempts:
                try:
                    with warnings.catch_warnings():  # "may be inaccurate": status says so
                        warnings.simplefilter("ignore", UserWarning)
                        m.problem.solve(solver=solver, warm_start=True, **kwargs)
                except _cp.SolverError:
                    continue
                if m.problem.status == _cp.OPTIMAL and m.u.value is not None:
                    return np.array(m.u.value, dtype=float)
            return None

    BACKENDS["qp-cvxpy"] = "cvxpy"
else:  # pragma: no cover
    CvxpyAllocator = None  # type: ignore[assignment,misc]
