"""The one place that maps a loop's integer code to its compiled functions.

numba compiles one specialisation for all loops; each function branches once on ``loop``.
Adding a loop adds one branch to each function here (and its module beside this one).
"""

from __future__ import annotations

from .._jit import inlined
from . import fl3, fl4, gait
from . import realism as RL

__all__ = ["build_problem", "plant", "build_problem_x", "plant_x", "record_loop", "measure",
           "speeds", "at_limit", "project"]

FL3, GAIT, FL4 = fl3.CODE, gait.CODE, fl4.CODE


@inlined
def build_problem(loop, t, s, P, RP, ref, B, nu, lo, hi, up, need_pref):
    """Fill the allocation problem at (t, s); return the number of inputs.  No fault has
    happened (see :func:`build_problem_x` for the loop with its realism state)."""
    return build_problem_x(loop, t, s, P, RL.NO_FAULT, RP, ref, B, nu, lo, hi, up, need_pref)


@inlined
def plant(loop, t, s, u, P, RP, ref, ds):
    """State derivative of the plant under the inputs u, no fault having happened."""
    plant_x(loop, t, s, u, P, RL.NO_FAULT, RP, ref, ds)


@inlined
def build_problem_x(loop, t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref):
    """Fill the allocation problem at (t, s) (s as the controller measures it); return the
    number of inputs.  X is the realism state (:func:`.realism.new_state`)."""
    if loop == FL3:
        return fl3.build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref)
    if loop == GAIT:
        return gait.build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref)
    return fl4.build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref)


@inlined
def plant_x(loop, t, s, u, P, X, RP, ref, ds):
    """State derivative of the plant under the inputs u (design section 4), with the
    realism state X."""
    if loop == FL3:
        fl3.derivative(t, s, u, P, X, RP, ref, ds)
    elif loop == GAIT:
        gait.derivative(t, s, u, P, X, RP, ref, ds)
    else:
        fl4.derivative(t, s, u, P, X, RP, ref, ds)


@inlined
def record_loop(loop, t, s, u, P, X, RP, ref, row):
    """The loop's columns of a row; returns the q the propellers realise (for the split)."""
    if loop == FL3:
        return fl3.record(t, s, u, P, X, RP, ref, row)
    if loop == GAIT:
        return gait.record(t, s, u, P, X, RP, ref, row)
    return fl4.record(t, s, u, P, X, RP, ref, row)


@inlined
def measure(loop, s, X, P, m):
    """The state as the controller measures it (realised speeds, noise) into m."""
    if loop == FL3:
        fl3.measure(s, X, P, m)
    elif loop == GAIT:
        gait.measure(s, X, P, m)
    else:
        fl4.measure(s, X, P, m)


@inlined
def speeds(loop, s, u, P):
    if loop == FL3:
        return fl3.speeds(s, u, P)
    if loop == GAIT:
        return gait.speeds(s, u, P)
    return fl4.speeds(s, u, P)


@inlined
def at_limit(loop, s, u, P):
    if loop == FL3:
        return fl3.at_limit(s, u, P)
    if loop == GAIT:
        return gait.at_limit(s, u, P)
    return fl4.at_limit(s, u, P)


@inlined
def project(loop, s, P):
    if loop == FL3:
        fl3.project(s, P)
    elif loop == GAIT:
        gait.project(s, P)
    else:
        fl4.project(s, P)
