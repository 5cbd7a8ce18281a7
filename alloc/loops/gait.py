"""The gait plan (paper section 5, eq. 18-20): the tilt is prescribed, inputs omega^2.

The mid line is scheduled along the reference acceleration, ``phi(t) = beta(t)`` (on the
circle ``beta = Omega t``: eq. 18's ``alpha = Omega t / (1 - r)``, the paper's I_T/T_B being
I_T/I_B).  What is left is square: state ``x y vx vy``, inputs ``q = (omega1^2, omega2^2)``
with ``a = (1/m) R(beta) J_theta q`` (eq. 19) and
``nu = a_r + k1 (v_r - v) + k2 (p_r - p)`` (eq. 20).  Bounds ``w_min^2 <= q <= w_max^2``.
The plant realises no negative thrust (nor more than ``w_max^2``) unless its saturation
model is ``none``: the paper's clipping.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from ..references import kernel as RK
from . import params as PV
from . import realism as RL
from .base import LoopSpec, flush_denormals, register_loop, thrust_columns
from .params import P_ANY, P_K1, P_K2, P_PR, P_R, P_REAL, P_SAT, P_WMAX, P_WMIN, SAT_NONE

CODE = 1
GAIT_SPEC = register_loop(LoopSpec(
    module=__name__, name="gait", code=CODE, order=2,
    state_names=("x", "y", "vx", "vy"),
    input_names=("q1_cmd", "q2_cmd"),
    extra_columns=(),
    initial_keys=("position", "velocity"),
    reference_order=2, tilt_scheduled=True,
    description="gait plan, alpha = beta(t)/(1-r) prescribed, inputs omega^2 (paper eq. 18-20)"))


def pack(scenario) -> np.ndarray:
    """The parameter vector the gait plan's kernels read: the shared entries and the two
    gains (the tilt is prescribed: no rate bounds, no hold gains)."""
    P = PV.pack_shared(scenario, PV.new_vector())
    PV.pack_gains(scenario, P)
    return RL.pack_realism(scenario, P)


@inlined
def realised_q(q, P):
    """The omega^2 a propeller really produces for the commanded q -- no negative thrust,
    nor more than omega_max^2, unless the plant model is ``none``."""
    if P[P_SAT] == SAT_NONE:
        return q
    return min(max(q, 0.0), P[P_WMAX] * P[P_WMAX])


@inlined
def build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref):
    RK.evaluate(RP, t, 2, ref)
    cb, sb = RK.direction(ref)
    c1x, c1y, c2x, c2y = thrust_columns(cb, sb, P)
    real = P[P_ANY] != 0.0
    if real:  # a detected fault in the controller's model
        c1x, c1y, c2x, c2y = RL.scale_model(c1x, c1y, c2x, c2y, X)
    B[0, 0] = c1x
    B[1, 0] = c1y
    B[0, 1] = c2x
    B[1, 1] = c2y
    k1, k2 = P[P_K1], P[P_K2]
    nu[0] = ref[2, 0] + k1 * (ref[1, 0] - s[2]) + k2 * (ref[0, 0] - s[0])
    nu[1] = ref[2, 1] + k1 * (ref[1, 1] - s[3]) + k2 * (ref[0, 1] - s[1])
    wmin = max(P[P_WMIN], 0.0)
    wmax = P[P_WMAX]
    for i in range(2):
        lo[i] = wmin * wmin
        hi[i] = wmax * wmax
        up[i] = 0.0
    if real:
        RL.pin_faulted(X, B, lo, hi)
    return 2


@inlined
def _plant_q(s, u, X, P):
    """The omega^2 the propellers realise: the command's, or the motors' / a stuck one's."""
    q1 = realised_q(u[0], P)
    q2 = realised_q(u[1], P)
    if P[P_REAL] != 0.0:
        w1, w2 = speeds(s, u, P)
        r1, r2 = RL.realised(w1, w2, s, X, P)
        q1 = realised_q(math.copysign(r1 * r1, r1), P)
        q2 = realised_q(math.copysign(r2 * r2, r2), P)
    return q1, q2


@hot
def _derivative_real(t, s, u, P, X, RP, ref, ds):
    # the plant's own clock: the schedule is a function of time, so it evaluates the
    # reference direction at t itself (the controller may be held over the step)
    RK.evaluate(RP, t, 2, ref)
    cb, sb = RK.direction(ref)
    if P[P_PR] != P[P_R]:  # the plant's yaw coupling turns the scheduled tilt differently
        phi = RK.angle(RP, t, ref) * (1.0 - P[P_PR]) / (1.0 - P[P_R])
        cb = math.cos(phi)
        sb = math.sin(phi)
    q1, q2 = _plant_q(s, u, X, P)
    c1x, c1y, c2x, c2y = RL.plant_columns(cb, sb, P, X)
    ds[0] = s[2]
    ds[1] = s[3]
    ds[2] = c1x * q1 + c2x * q2
    ds[3] = c1y * q1 + c2y * q2
    RL.add_wind(t, P, ds)
    w1, w2 = speeds(s, u, P)
    RL.motor_derivative(w1, w2, s, X, P, ds)


@inlined
def derivative(t, s, u, P, X, RP, ref, ds):
    if P[P_ANY] != 0.0:  # a realism feature on (alloc/loops/realism.py)
        _derivative_real(t, s, u, P, X, RP, ref, ds)
        return
    # the plant's own clock: the schedule is a function of time, so it evaluates the
    # reference direction at t itself (the controller may be held over the step)
    RK.evaluate(RP, t, 2, ref)
    cb, sb = RK.direction(ref)
    q1 = realised_q(u[0], P)
    q2 = realised_q(u[1], P)
    c1x, c1y, c2x, c2y = thrust_columns(cb, sb, P)
    ds[0] = s[2]
    ds[1] = s[3]
    ds[2] = c1x * q1 + c2x * q2
    ds[3] = c1y * q1 + c2y * q2


@hot
def measure(s, X, P, m):
    """What the controller measures (position and velocity), plus noise."""
    for j in range(s.shape[0]):
        m[j] = s[j]
    RL.noise_kinematics(m, X, P)


@inlined
def record(t, s, u, P, X, RP, ref, row):
    q1, q2 = _plant_q(s, u, X, P)
    row[5] = math.sqrt(max(q1, 0.0))
    row[6] = math.sqrt(max(q2, 0.0))
    row[7] = RK.angle(RP, t, ref) / (1.0 - P[P_R])
    row[11] = u[0]
    row[12] = u[1]
    return q1, q2


@inlined
def speeds(s, u, P):
    """Root of the omega^2 the plant realises (signed under ``none``)."""
    q1 = realised_q(u[0], P)
    q2 = realised_q(u[1], P)
    return math.copysign(math.sqrt(abs(q1)), q1), math.copysign(math.sqrt(abs(q2)), q2)


@inlined
def at_limit(s, u, P):
    wmin = max(P[P_WMIN], 0.0)
    wmax = P[P_WMAX]
    for i in range(2):
        if u[i] <= wmin * wmin * (1.0 + 1e-9) or u[i] >= wmax * wmax:
            return True
    return False


@inlined
def project(s, P):
    flush_denormals(s)
