"""The built-in allocators and library backends, listed by import string.

The registry (:mod:`.base`) fills itself from these tables on first use.  This module
imports nothing, so listing the allocators imports no method or library, and no module
imports one that imports it back: :mod:`.builtin` (the classes) imports :mod:`.base` and
this table, while :mod:`.base` reaches the classes only by their import strings, on the
first ``make_allocator``.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Entry", "BUILTINS", "LIBRARY_BACKENDS", "QPSOLVERS_MODULES"]

_PKG = "tiltalloc.alloc.allocators"


class Entry(NamedTuple):
    """One registry entry: import string, one-line description, loops, required modules,
    library (empty for the toolkit's own methods)."""

    target: str
    description: str
    loops: tuple[str, ...] = ("fl3", "gait", "fl4")
    requires: tuple[str, ...] = ()
    library: str = ""


#: the planar loops and the 3-D loop (``fl3d``, :mod:`tiltalloc.alloc.tilt3d`), for the
#: compiled methods that take any m x n problem
WITH_3D = ("fl3", "gait", "fl4", "fl3d")

BUILTINS: dict[str, Entry] = {
    "pinv": Entry(f"{_PKG}.builtin:Pinv",
                  "paper's pseudo-inverse B^T (B B^T)^-1 nu, no limits", WITH_3D),
    "wpinv": Entry(f"{_PKG}.builtin:WeightedPinv",
                   "weighted pseudo-inverse, min ||W_u u|| s.t. B u = nu (allocator.weights)",
                   WITH_3D),
    "nullspace": Entry(f"{_PKG}.builtin:NullSpace",
                       "pinv + (I - B+B) u_pref: null-space term holding the thrust split",
                       ("fl3", "fl4", "fl3d")),
    "gait": Entry(f"{_PKG}.builtin:GaitSchedule",
                  "gait scheduling: alpha rate prescribed, square system in omega",
                  ("fl3", "fl4", "fl3d")),
    "qp": Entry(f"{_PKG}.builtin:ActiveSetQP",
                "bounded least squares under the omega limits, native active-set solver",
                WITH_3D),
    "rpi": Entry(f"{_PKG}.builtin:RedistributedPinv",
                 "redistributed pseudo-inverse: saturated inputs fixed, rest re-allocated",
                 WITH_3D),
}
"""The toolkit's own methods (compiled kernels), in listing order."""

QPSOLVERS_MODULES: dict[str, str] = {
    "clarabel": "clarabel",
    "copt": "coptpy",
    "cvxopt": "cvxopt",
    "daqp": "daqp",
    "ecos": "ecos",
    "gurobi": "gurobipy",
    "highs": "highspy",
    "hpipm": "hpipm_python",
    "jaxopt_osqp": "jaxopt",
    "kvxopt": "kvxopt",
    "mosek": "mosek",
    "nppro": "nppro",
    "pdhcg": "pdhcg",
    "piqp": "piqp",
    "proxqp": "proxsuite",
    "pyqpmad": "pyqpmad",
    "qpalm": "qpalm",
    "qpax": "qpax",
    "qpoases": "qpoases",
    "qpswift": "qpSWIFT",
    "qtqp": "qtqp",
    "quadprog": "quadprog",
    "scs": "scs",
    "sip": "sip_qp_python",
}
"""qpsolvers backend -> the module it imports (qpsolvers 4.13's ``solvers/``); ``osqp`` is
left out, since ``qp-osqp`` drives OSQP directly.  A backend missing here is not listed; the
test ``test_qpsolvers_table_matches_qpsolvers`` compares this table with qpsolvers' own list."""

LIBRARY_BACKENDS: dict[str, Entry] = {
    "qp-osqp": Entry(f"{_PKG}.osqp_:OSQPAllocator",
                     "bounded QP through OSQP (sparse, warm-started, polished), Python loop",
                     requires=("osqp",), library="osqp"),
    **{f"qp-{b}": Entry(f"{_PKG}.qpsolvers_:Qpsolvers_{b}",
                        f"bounded QP through qpsolvers/{b}, Python loop",
                        requires=("qpsolvers", mod), library=f"qpsolvers/{b}")
       for b, mod in QPSOLVERS_MODULES.items()},
    "qp-cvxpy": Entry(f"{_PKG}.cvxpy_:CvxpyAllocator",
                      "bounded QP as a DPP CVXPY problem (CLARABEL), Python loop, slow",
                      requires=("cvxpy",), library="cvxpy"),
}
"""The library-backed references, each imported on first use, listed where installed."""
