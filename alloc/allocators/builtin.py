"""The built-in allocation methods (compiled kernels) and the library-backed references."""

from __future__ import annotations

from . import kernel
from .base import CompiledAllocator, register

__all__ = ["Pinv", "WeightedPinv", "NullSpace", "GaitSchedule", "ActiveSetQP", "RedistributedPinv",
           "QPSOLVERS_MODULES"]


@register("pinv")
class Pinv(CompiledAllocator):
    """The paper's minimum-norm inverse u = B^T (B B^T)^-1 nu (eq. 12); limits ignored."""

    description = "paper's pseudo-inverse B^T (B B^T)^-1 nu, no limits"
    kernel_id = kernel.PINV


@register("wpinv")
class WeightedPinv(CompiledAllocator):
    """Weighted minimum norm: minimise ||W_u u|| subject to B u = nu (``weights`` = W_u)."""

    description = "weighted pseudo-inverse, min ||W_u u|| s.t. B u = nu (allocator.weights)"
    kernel_id = kernel.WPINV


@register("nullspace")
class NullSpace(CompiledAllocator):
    """pinv plus the null-space term (I - B^+ B) u_pref.

    ``u_pref`` is the loop's split-holding rate: the tilt rate that keeps the thrusts' mid
    line on the direction to the centre (plus a correction with gain ``controller.hold_gain``),
    and zero propeller acceleration.  Its null-space part is exactly what ``pinv`` throws
    away, and what makes the split drift; keeping it holds the split still.
    """

    description = "pinv + (I - B+B) u_pref: null-space term holding the thrust split"
    kernel_id = kernel.NULLSPACE
    holds_split = True
    loops = ("fl3", "fl4")


@register("gait")
class GaitSchedule(CompiledAllocator):
    """Gait scheduling inside FL3/FL4: tilt rate prescribed, square 2 x 2 system in omega.

    The prescribed alpha' (alpha'') keeps the mid line pointing at the circle's centre (the
    loop's ``u_pref``); the propellers solve what is left.  The square solve is done as the
    bounded problem with the tilt input pinned (``qp`` with lo = hi = u_pref on the tilt), so
    that where the schedule would push a propeller past its bound -- the transient from the
    paper's initial state -- the propellers stay inside and the status says ``at_bound``.
    In the gait loop itself (already scheduled) it is the square inverse.
    """

    description = "gait scheduling: alpha rate prescribed, square system in omega"
    kernel_id = kernel.GAIT
    honours_limits = True
    holds_split = True
    loops = ("fl3", "fl4")


@register("qp")
class ActiveSetQP(CompiledAllocator):
    """The bounded problem, solved exactly in the compiled loop by the project's active-set
    solver (QCAT's ``wls_alloc`` family), warm-started from the last working set.

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2 subject to lo <= u <= hi, with
    the bounds the loop derives from ``limits.*``.  ``u_p`` = 0 unless
    ``allocator.use_preference`` is set.  Cross-checked against OSQP, daqp and cvxpy.
    """

    description = "bounded least squares under the omega limits, native active-set solver"
    kernel_id = kernel.QP
    honours_limits = True

    def reset(self) -> None:
        super().reset()
        self._ws[:] = 0.0


@register("rpi")
class RedistributedPinv(CompiledAllocator):
    """Redistributed pseudo-inverse: saturated inputs fixed at their limit, the rest
    re-allocated (QCAT's cascaded generalised inverse)."""

    description = "redistributed pseudo-inverse: saturated inputs fixed, rest re-allocated"
    kernel_id = kernel.RPI
    honours_limits = True


# --- the library-backed references: listed here, imported on first use ---------------------
#
# Each lives in its own module (qpsolvers' layout) that imports its library at the top; the
# registry names the class by import string and lists it only where the library is found
# (importlib.util.find_spec), so that listing the allocators imports none of them.

_PKG = "tiltalloc.alloc.allocators"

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

register("qp-osqp", "bounded QP through OSQP (sparse, warm-started, polished), Python loop",
         target=f"{_PKG}.osqp_:OSQPAllocator", requires=("osqp",), library="osqp")
for _backend, _module in QPSOLVERS_MODULES.items():
    register(f"qp-{_backend}", f"bounded QP through qpsolvers/{_backend}, Python loop",
             target=f"{_PKG}.qpsolvers_:Qpsolvers_{_backend}",
             requires=("qpsolvers", _module), library=f"qpsolvers/{_backend}")
register("qp-cvxpy", "bounded QP as a DPP CVXPY problem (CLARABEL), Python loop, slow",
         target=f"{_PKG}.cvxpy_:CvxpyAllocator", requires=("cvxpy",), library="cvxpy")
