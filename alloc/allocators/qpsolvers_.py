"""``qp-<backend>``: the allocation QP through any installed :mod:`qpsolvers` backend.

Imported on first use of a ``qp-<backend>`` name.  The registry lists them without importing
this module or qpsolvers (:data:`.builtin.QPSOLVERS_MODULES`, each name only where both
qpsolvers and the backend's module are installed); ``osqp`` is left out, as ``qp-osqp``
drives OSQP directly (:mod:`.osqp_`).  One class per backend, made on first use:
:func:`backend_class`, also reachable as the module attribute ``Qpsolvers_<backend>`` (which
is what the registry imports, and what pickle finds).  The rules every library-backed
allocator follows are in :mod:`.library`.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .library import CLARABEL_TIGHT, QPAllocator, finite_bound_rows, qp_matrices

__all__ = ["QpsolversAllocator", "backend_class", "SOLVER_TOLERANCES"]

SOLVER_TOLERANCES: dict[str, dict[str, Any] | tuple[dict[str, Any], ...]] = {
    "daqp": {"primal_tol": 1e-12, "dual_tol": 1e-12},
    "quadprog": {},
    "clarabel": (CLARABEL_TIGHT,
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

    def __init__(self, **options):
        super().__init__(**options)
        user = self.options.get("solver_settings")
        tol = SOLVER_TOLERANCES.get(self.solver, {})
        self._attempts = ((dict(user),) if user is not None
                          else tol if isinstance(tol, tuple) else (tol,))
        self.lifted = self.solver not in qpsolvers.dense_solvers

    def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
        G, h = finite_bound_rows(lo, hi)
        if not self.lifted:
            P, q = qp_matrices(B, nu, u_p, wv, wu, eps)
        else:
            r = math.sqrt(eps) * np.abs(wu)
            R = np.vstack([wv[:, None] * B, np.diag(r)])
            s = np.concatenate([wv * nu, r * u_p])
            if self.solver in _SCALED:
                k = 1.0 / max(float(np.max(np.abs(R))), 1e-300)
                R, s = k * R, k * s
            R = sp.csc_matrix(R)
            G = None if G is None else sp.csc_matrix(G)
        for kwargs in self._attempts:
            if not self.lifted:
                x = qpsolvers.solve_qp(P, q, G, h, solver=self.solver, verbose=False,
                                        **kwargs)
            else:
                x = qpsolvers.solve_ls(R, s, G, h, solver=self.solver, verbose=False,
                                        sparse_conversion=True, **kwargs)
            if x is not None:
                return np.asarray(x, dtype=float)
        return None


_CLASSES: dict[str, type[QpsolversAllocator]] = {}
_PREFIX = "Qpsolvers_"


def backend_class(solver: str) -> type[QpsolversAllocator]:
    """The allocator class of one qpsolvers backend (made once, ``Qpsolvers_<solver>``).

    Raises
    ------
    ValueError
        When qpsolvers cannot load that backend (``qpsolvers.available_solvers``).
    """
    cls = _CLASSES.get(solver)
    if cls is None:
        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"qpsolvers cannot load its {solver!r} backend; it has: "
                             f"{', '.join(sorted(qpsolvers.available_solvers))}")
        cls = _CLASSES[solver] = type(f"{_PREFIX}{solver}", (QpsolversAllocator,), {
            "__doc__": f"The bounded QP through qpsolvers' {solver!r} backend.",
            "__module__": __name__,
            "solver": solver,
        })
    return cls


def __getattr__(name: str) -> Any:
    # ``Qpsolvers_<backend>``: what the registry's import strings and pickle look up
    if name.startswith(_PREFIX):
        try:
            return backend_class(name[len(_PREFIX):])
        except ValueError as exc:
            raise AttributeError(str(exc)) from None
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
