"""The built-in allocation methods (compiled kernels).

They are registered by import string from :mod:`.catalog` (which also holds their
descriptions and the library backends' entries), so this module registers nothing and the
registry never imports it to list them.
"""

from __future__ import annotations

from . import kernel
from .base import CompiledAllocator
from .catalog import BUILTINS, QPSOLVERS_MODULES

__all__ = ["Pinv", "WeightedPinv", "NullSpace", "GaitSchedule", "ActiveSetQP", "RedistributedPinv",
           "QPSOLVERS_MODULES"]


class Pinv(CompiledAllocator):
    """The paper's minimum-norm inverse u = B^T (B B^T)^-1 nu (eq. 12); limits ignored."""

    description = BUILTINS["pinv"].description
    kernel_id = kernel.PINV


class WeightedPinv(CompiledAllocator):
    """Weighted minimum norm: minimise ||W_u u|| subject to B u = nu (``weights`` = W_u)."""

    description = BUILTINS["wpinv"].description
    kernel_id = kernel.WPINV


class NullSpace(CompiledAllocator):
    """pinv plus the null-space term (I - B^+ B) u_pref.

    ``u_pref`` is the loop's split-holding rate: the tilt rate that keeps the thrusts' mid
    line on the direction to the centre (plus a correction with gain ``controller.hold_gain``),
    and zero propeller acceleration.  Its null-space part is exactly what ``pinv`` throws
    away, and what makes the split drift; keeping it holds the split still.
    """

    description = BUILTINS["nullspace"].description
    kernel_id = kernel.NULLSPACE
    holds_split = True
    loops = ("fl3", "fl4", "fl3d")


class GaitSchedule(CompiledAllocator):
    """Gait scheduling inside FL3/FL4: tilt rate prescribed, square 2 x 2 system in omega.

    The prescribed alpha' (alpha'') keeps the mid line pointing at the circle's centre (the
    loop's ``u_pref``); the propellers solve what is left.  The square solve is done as the
    bounded problem with the tilt input pinned (``qp`` with lo = hi = u_pref on the tilt), so
    that where the schedule would push a propeller past its bound -- the transient from the
    paper's initial state -- the propellers stay inside and the status says ``at_bound``.
    In the gait loop itself (already scheduled) it is the square inverse.  In the 3-D loop
    (``fl3d``) it pins the rates of the null-space coordinates of the actuator state
    (:mod:`tiltalloc.alloc.tilt3d.gait`).
    """

    description = BUILTINS["gait"].description
    kernel_id = kernel.GAIT
    honours_limits = True
    holds_split = True
    loops = ("fl3", "fl4", "fl3d")


class ActiveSetQP(CompiledAllocator):
    """The bounded problem, solved exactly in the compiled loop by the project's active-set
    solver (QCAT's ``wls_alloc`` family), warm-started from the last working set.

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2 subject to lo <= u <= hi, with
    the bounds the loop derives from ``limits.*``.  ``u_p`` = 0 unless
    ``allocator.use_preference`` is set.  Cross-checked against OSQP, daqp and cvxpy.
    """

    description = BUILTINS["qp"].description
    kernel_id = kernel.QP
    honours_limits = True

    def reset(self) -> None:
        super().reset()
        self._ws[:] = 0.0


class RedistributedPinv(CompiledAllocator):
    """Redistributed pseudo-inverse: saturated inputs fixed at their limit, the rest
    re-allocated (QCAT's cascaded generalised inverse)."""

    description = BUILTINS["rpi"].description
    kernel_id = kernel.RPI
    honours_limits = True


# the catalog is the one source of the names: a class imported directly (not through the
# registry) carries its registered name too
for _name, _entry in BUILTINS.items():
    globals()[_entry.target.partition(":")[2]].name = _name
del _name, _entry
