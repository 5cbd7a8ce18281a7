"""The built-in allocation methods (compiled kernels) and the library-backed references."""

from __future__ import annotations

from . import kernel
from .base import CompiledAllocator, register

__all__ = ["Pinv", "WeightedPinv", "NullSpace", "GaitSchedule"]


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
    loops = ("fl3", "fl4")


@register("gait")
class GaitSchedule(CompiledAllocator):
    """Gait scheduling inside FL3/FL4: tilt rate prescribed, square 2 x 2 system in omega.

    The prescribed alpha' (alpha'') keeps the mid line pointing at the circle's centre (the
    loop's ``u_pref``); the propellers solve what is left.  If a propeller stops (the 2 x 2
    part singular) it falls back to the ``nullspace`` solution and says so (status fallback).
    """

    description = "gait scheduling: alpha rate prescribed, square system in omega"
    kernel_id = kernel.GAIT
    loops = ("fl3", "fl4")
