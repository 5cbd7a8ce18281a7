"""``qp-cvxpy``: the allocation QP as a parameterised (DPP) CVXPY problem.

Imported on first use of ``qp-cvxpy`` (the registry lists it from :mod:`.builtin` where
``cvxpy`` is installed).  The objective is kept in least-squares form,
``||A u - b||^2 + ||r * u - c||^2`` with parameters ``A = W_v B``, ``b = W_v nu``,
``r = sqrt(eps) w_u``, ``c = r * u_p``, and the bounds are parameters ``u[i] >= lo[i]``,
``u[i] <= hi[i]`` for the finite entries only, so infinite bounds never reach the solver
(no large stand-in values).  The rules every library-backed allocator follows are in
:mod:`.library`.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, ClassVar

import cvxpy as cp
import numpy as np

from .library import CLARABEL_TIGHT, QPAllocator

__all__ = ["CvxpyAllocator"]


class _CvxpyModel:
    """One compiled DPP problem: ``m`` objectives, ``n`` inputs, finite bounds at fixed
    positions."""

    def __init__(self, n: int, lo_idx: tuple[int, ...], hi_idx: tuple[int, ...], m: int = 2):
        self.u = cp.Variable(n)
        self.A = cp.Parameter((m, n))
        self.b = cp.Parameter(m)
        self.r = cp.Parameter(n, nonneg=True)
        self.c = cp.Parameter(n)
        self.lo_idx, self.hi_idx = list(lo_idx), list(hi_idx)
        self.lo = cp.Parameter(len(lo_idx)) if lo_idx else None
        self.hi = cp.Parameter(len(hi_idx)) if hi_idx else None
        cons = []
        if self.lo is not None:
            cons.append(self.u[self.lo_idx] >= self.lo)
        if self.hi is not None:
            cons.append(self.u[self.hi_idx] <= self.hi)
        obj = (cp.sum_squares(self.A @ self.u - self.b)
               + cp.sum_squares(cp.multiply(self.r, self.u) - self.c))
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        assert self.problem.is_dpp()


_CVXPY_MODELS: dict[tuple, _CvxpyModel] = {}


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

    #: (solver, settings) tried in turn until one reports optimal.  CLARABEL at its
    #: tightest can stop on "insufficient progress" or hit its iteration limit (rare
    #: narrow intervals); cvxpy's OSQP (polished) then takes over, and CLARABEL at
    #: 1e-10 (accurate to ~1e-6 on the worst-conditioned) comes last.
    attempts: ClassVar[tuple[tuple[str, dict[str, Any]], ...]] = (
        ("CLARABEL", CLARABEL_TIGHT),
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
    def _model(n: int, lo: np.ndarray, hi: np.ndarray, m: int = 2) -> _CvxpyModel:
        """The compiled model for this shape (shared by all instances: the weights are
        parameters too, so a model holds no state but the solver's warm start)."""
        key = (n, tuple(int(i) for i in np.flatnonzero(np.isfinite(lo))),
               tuple(int(i) for i in np.flatnonzero(np.isfinite(hi))), m)
        model = _CVXPY_MODELS.get(key)
        if model is None:
            model = _CVXPY_MODELS[key] = _CvxpyModel(*key)
        return model

    def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
        n = B.shape[1]
        m = self._model(n, lo, hi, B.shape[0])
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
            except cp.SolverError:
                continue
            if m.problem.status == cp.OPTIMAL and m.u.value is not None:
                return np.array(m.u.value, dtype=float)
