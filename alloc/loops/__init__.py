"""The feedback-linearisation loops, one spec per file (design section 3).

Every loop has one shape: from the state it builds the *allocation problem* -- the
effectiveness ``B``, the virtual command ``nu`` that ``B u`` must produce (for FL4 already net
of the drift term ``M``), bounds ``lo <= u <= hi`` derived from the propeller limits, and a
preferred input ``u_pref`` that holds the thrust split -- and hands it to an allocator.  The
loop never solves anything itself.  The plant then integrates the allocated inputs under one
of the saturation models of design section 4.

====  =======================  ===========================  =============================
loop  inputs u                 relation                     state
====  =======================  ===========================  =============================
fl3   (w1', w2', alpha')       jerk = B u (eq. 9-14)        x y vx vy w1 w2 alpha
gait  q = (w1^2, w2^2)         a = (1/m) R(beta) J q        x y vx vy (eq. 18-20)
fl4   (w1'', w2'', alpha'')    snap = M + B u (eq. 21-29)   x y vx vy w1 w2 w1' w2' a a'
====  =======================  ===========================  =============================

Each loop module (:mod:`.fl3`, :mod:`.gait`, :mod:`.fl4`) owns its state layout, inputs,
CSV columns, initial state, bounds, preference and plant derivative, as compiled functions of
one set of names (``build``, ``derivative``, ``record``, ...); the simulator compiles one
kernel per loop against them.  To add a loop: a new module with those functions and a
:class:`~.base.LoopSpec` registered with ``module=__name__``, and its import below.
"""

from .base import LOOPS, LoopSpec, get_loop, register_loop
from .fl3 import FL3_SPEC
from .fl4 import FL4_SPEC
from .gait import GAIT_SPEC
from .params import (
    N_PARAMS,
    P_CTH,
    P_EQ27,
    P_GAMMA,
    P_HOLD1,
    P_HOLD2,
    P_K1,
    P_K2,
    P_K3,
    P_K4,
    P_KF,
    P_MASS,
    P_R,
    P_SAT,
    P_STH,
    P_THETA,
    P_TILT_RATE,
    P_WMAX,
    P_WMIN,
    SAT_CLAMP,
    SAT_CLIP,
    SAT_NONE,
    SATURATION_MODELS,
)

# the loops' integer codes (read them from a spec: ``spec.code``)
FL3, GAIT, FL4 = FL3_SPEC.code, GAIT_SPEC.code, FL4_SPEC.code

__all__ = ["LoopSpec", "LOOPS", "get_loop", "register_loop", "SATURATION_MODELS",
           "FL3_SPEC", "GAIT_SPEC", "FL4_SPEC", "FL3", "GAIT", "FL4", "N_PARAMS",
           "SAT_NONE", "SAT_CLAMP", "SAT_CLIP",
           # the layout of the parameter vector P the kernels read
           "P_MASS", "P_KF", "P_THETA", "P_R", "P_K1", "P_K2", "P_K3", "P_K4", "P_WMIN",
           "P_WMAX", "P_GAMMA", "P_SAT", "P_EQ27", "P_HOLD1", "P_HOLD2", "P_TILT_RATE",
           "P_CTH", "P_STH"]
