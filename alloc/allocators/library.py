"""The shared base of the library-backed allocators: the references for the native ``qp``.

Every allocator built on :class:`QPAllocator` solves the problem form of design section 6,

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi,

with ``W_v = diag(output_weights)``, ``W_u = diag(weights)``, ``eps = epsilon`` and
``u_p = u_pref`` when ``use_preference`` is set (zero otherwise).  As a QP in ``u``,

    minimise 1/2 u^T P u + q^T u,   P = 2 (B^T W_v^2 B + eps W_u^2),
                                    q = -2 (B^T W_v^2 nu + eps W_u^2 u_p)

(:func:`qp_matrices`).  ``P``'s condition number is ~1/eps along the null space of ``B``;
active-set solvers do not mind, but interior-point and ADMM solvers lose accuracy there,
so those get the equivalent least-squares form (auxiliary ``z = W_v (B u - nu)``).

The backends, one module each (qpsolvers' layout), imported only when first used -- the
registry lists them from :mod:`.builtin` without importing them, each only where its library
is installed:

``qp-osqp`` (:mod:`.osqp_`)
    OSQP directly, on the least-squares form: one solver per input count, set up once with
    a fixed sparse pattern and updated in place on every call; warm-started, polished.
``qp-<name>`` (:mod:`.qpsolvers_`)
    every qpsolvers backend except ``osqp`` (covered above), e.g. ``qp-daqp``,
    ``qp-quadprog`` (dense: ``solve_qp``), ``qp-clarabel``, ``qp-highs``, ``qp-scs``
    (sparse: ``solve_ls`` on the lifted least-squares form), at tight tolerances.
    ``qp-highs`` and ``qp-scs`` reach only ~1e-5: they are registered, not used as references.
``qp-cvxpy`` (:mod:`.cvxpy_`)
    a parameterised (DPP) CVXPY problem, compiled once per input count and pattern of finite
    bounds, solved by CLARABEL at tight tolerance (OSQP if it stalls).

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
from abc import abstractmethod
from typing import Any, ClassVar

import numpy as np

from .base import (
    AT_BOUND,
    FALLBACK,
    NONFINITE,
    OK,
    AllocationProblem,
    AllocationResult,
    Allocator,
    library_backends,
)

__all__ = ["QPAllocator", "qp_matrices", "sanitise_bounds", "fallback_point", "bound_status",
           "finite_bound_rows", "BACKENDS", "BOUND_TOL", "CLARABEL_TIGHT"]

BOUND_TOL = 1e-9
"""A bound counts as active when ``|u_i - bound_i| <= BOUND_TOL * (1 + |u_i|)``."""

BACKENDS: dict[str, str] = library_backends()
"""Registered name -> library of every library-backed allocator whose library is installed
(found without importing it)."""

CLARABEL_TIGHT: dict[str, Any] = {
    "tol_gap_abs": 1e-14, "tol_gap_rel": 1e-14, "tol_feas": 1e-14, "tol_ktratio": 1e-10,
    # the default static regularisation (1e-8) sits above the smallest curvature
    # 2 eps w_u^2 and alone leaves errors of ~1e-6
    "static_regularization_constant": 1e-14, "max_iter": 200,
}
"""CLARABEL's tightest settings, used through qpsolvers and through CVXPY."""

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
    B : ndarray, shape (m, n)
        Effectiveness.
    nu : ndarray, shape (m,)
        Virtual command.
    u_p : ndarray, shape (n,)
        Preferred input (zeros when the preference is not used).
    wv, wu : ndarray
        Diagonals of ``W_v`` (m) and ``W_u`` (n).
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
    any_shape: ClassVar[bool] = True       # any m x n (m objectives, n inputs)

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        self.epsilon = float(o.get("epsilon", 1e-6))
        self.use_preference = bool(o.get("use_preference", False))
        self._weights = o.get("weights", [1.0, 1.0, 1.0])
        self._output_weights = o.get("output_weights", [1.0, 1.0])
        self.failures = 0
        self._w: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def weights(self, n: int, m: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Diagonals ``(w_v, w_u)`` of ``W_v`` (m objectives) and ``W_u`` (n inputs), the
        options padded with ones."""
        w = self._w.get((m, n))
        if w is None:
            w = self._w[(m, n)] = (_vector(self._output_weights, m), _vector(self._weights, n))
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
        wv, wu = self.weights(B.shape[1], B.shape[0])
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


def finite_bound_rows(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray | None,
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
