"""Fourth-derivative feedback linearisation (paper section 6.1, eq. 21-29).

State ``x y vx vy omega1 omega2 omega1' omega2' alpha alpha'``; inputs
``u = (omega1'', omega2'', alpha'')`` with ``snap = M + B u``.  The controller computes the
acceleration and jerk from its model and the measured omega, omega', alpha, alpha'::

    j = phi' perp(a) + (1/m) R J q',   M = -phi'^2 a + 2 phi' perp((1/m) R J q')
                                           + (1/m) R J (2 w1'^2, 2 w2'^2)

and ``nu = s_r + k1 (j_r - j) + k2 (a_r - a) + k3 (v_r - v) + k4 (p_r - p) - M``.  The exact
tilt column of B carries (1 - r); the paper's eq. 27 drops it
(``controller.effectiveness = paper_eq27``).  Bounds: the critically damped second-order
form ``w'' >= -2 gamma w' - gamma^2 (w - w_min)`` (and its mirror at ``w_max``);
``|alpha''| <= limits.tilt_rate``.  Preference: the second-order version of FL3's, gains
``controller.hold_gain``, ``controller.hold_gain2``.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from ..references import kernel as RK
from . import params as PV
from . import realism as RL
from .base import (
    LoopSpec,
    effective_q,
    flush_denormals,
    planar_motion,
    register_loop,
    remember_mid_line,
    speed_at_limit,
    thrust_columns,
)
from .params import (
    P_ANY,
    P_EQ27,
    P_GAMMA,
    P_HOLD1,
    P_HOLD2,
    P_K1,
    P_K2,
    P_K3,
    P_K4,
    P_MOTOR,
    P_PR,
    P_R,
    P_REAL,
    P_SAT,
    P_TILT_RATE,
    P_WMAX,
    P_WMIN,
    SAT_CLAMP,
)

CODE = 2
FL4_SPEC = register_loop(LoopSpec(
    module=__name__, name="fl4", code=CODE, order=4,
    state_names=("x", "y", "vx", "vy", "omega1", "omega2", "domega1", "domega2", "alpha",
                 "dalpha"),
    input_names=("ddomega1", "ddomega2", "ddalpha"),
    extra_columns=("domega1", "domega2", "dalpha"),
    initial_keys=("position", "velocity", "omega", "domega", "alpha", "dalpha"),
    reference_order=4, tilt_scheduled=False, split_order=2,
    description="fourth-derivative FL, inputs (omega1'', omega2'', alpha'') (paper eq. 21-29)"))


def pack(scenario) -> np.ndarray:
    """The parameter vector FL4's kernels read: the shared entries, the four gains, the rate
    bounds, the effectiveness (exact, or the paper's eq. 27) and the two hold gains."""
    c = scenario.data["controller"]
    P = PV.pack_shared(scenario, PV.new_vector())
    PV.pack_gains(scenario, P)
    PV.pack_rate_limits(scenario, P)
    P[P_EQ27] = 1.0 if c["effectiveness"] == "paper_eq27" else 0.0
    P[P_HOLD1], P[P_HOLD2] = c["hold_gain"], c["hold_gain2"]
    return RL.pack_realism(scenario, P)

W1, W2, DW1, DW2, ALPHA, DALPHA = 4, 5, 6, 7, 8, 9


@inlined
def build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref):
    RK.evaluate(RP, t, 4, ref)
    one_r = 1.0 - P[P_R]
    w1 = s[W1]
    w2 = s[W2]
    phi = one_r * s[ALPHA]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    remember_mid_line(ref, phi, cphi, sphi)
    c1x, c1y, c2x, c2y = thrust_columns(cphi, sphi, P)
    real = P[P_ANY] != 0.0
    if real:  # a detected fault in the controller's model
        c1x, c1y, c2x, c2y = RL.scale_model(c1x, c1y, c2x, c2y, X)
    q1 = w1 * w1
    q2 = w2 * w2
    ax = c1x * q1 + c2x * q2
    ay = c1y * q1 + c2y * q2
    B[0, 0] = 2.0 * w1 * c1x
    B[1, 0] = 2.0 * w1 * c1y
    B[0, 1] = 2.0 * w2 * c2x
    B[1, 1] = 2.0 * w2 * c2y
    tilt = one_r if P[P_EQ27] == 0.0 else 1.0  # the paper's eq. 27 drops the (1 - r)
    B[0, 2] = -tilt * ay
    B[1, 2] = tilt * ax
    dw1 = s[DW1]
    dw2 = s[DW2]
    dphi = one_r * s[DALPHA]
    dq1 = 2.0 * w1 * dw1
    dq2 = 2.0 * w2 * dw2
    # (1/m) R J q' and the jerk j = phi' perp(a) + (1/m) R J q'
    bx = c1x * dq1 + c2x * dq2
    by = c1y * dq1 + c2y * dq2
    jx = -dphi * ay + bx
    jy = dphi * ax + by
    # drift term M = -phi'^2 a + 2 phi' perp((1/m) R J q') + (1/m) R J (2 w1'^2, 2 w2'^2)
    e1 = 2.0 * dw1 * dw1
    e2 = 2.0 * dw2 * dw2
    mx = -dphi * dphi * ax - 2.0 * dphi * by + c1x * e1 + c2x * e2
    my = -dphi * dphi * ay + 2.0 * dphi * bx + c1y * e1 + c2y * e2
    k1, k2, k3, k4 = P[P_K1], P[P_K2], P[P_K3], P[P_K4]
    nu[0] = (ref[4, 0] + k1 * (ref[3, 0] - jx) + k2 * (ref[2, 0] - ax)
             + k3 * (ref[1, 0] - s[2]) + k4 * (ref[0, 0] - s[0])) - mx
    nu[1] = (ref[4, 1] + k1 * (ref[3, 1] - jy) + k2 * (ref[2, 1] - ay)
             + k3 * (ref[1, 1] - s[3]) + k4 * (ref[0, 1] - s[1])) - my
    g = P[P_GAMMA]
    wmin = P[P_WMIN]
    wmax = P[P_WMAX]
    lo[0] = -2.0 * g * dw1 - g * g * (w1 - wmin)
    lo[1] = -2.0 * g * dw2 - g * g * (w2 - wmin)
    hi[0] = -2.0 * g * dw1 + g * g * (wmax - w1) if wmax < np.inf else np.inf
    hi[1] = -2.0 * g * dw2 + g * g * (wmax - w2) if wmax < np.inf else np.inf
    lo[2] = -P[P_TILT_RATE]
    hi[2] = P[P_TILT_RATE]
    if real:
        RL.pin_faulted(X, B, lo, hi)
    if need_pref:
        cb, sb = RK.direction(ref)
        e_phi = math.atan2(sb * cphi - cb * sphi, cb * cphi + sb * sphi)  # wrap(beta - phi)
        db = RK.turn_rate(ref)
        ddb = RK.turn_accel(ref, db)
        h1, h2 = P[P_HOLD1], P[P_HOLD2]
        up[0] = -0.5 * (h1 * (dw1 - dw2) + h2 * (w1 - w2))
        up[1] = 0.5 * (h1 * (dw1 - dw2) + h2 * (w1 - w2))
        up[2] = (ddb + h1 * (db - dphi) + h2 * e_phi) / one_r
    return 3


@hot
def _derivative_real(t, s, u, P, X, RP, ref, ds):
    RL.propeller_plant_motion(t, (1.0 - P[P_PR]) * s[ALPHA], s[W1], s[W2], s, X, P, ds)
    # without a motor lag the rate cap acts on omega itself
    _speed_rates(s, u, P, ds, P[P_MOTOR] == 0.0)
    RL.motor_derivative(s[W1], s[W2], s, X, P, ds)


@inlined
def derivative(t, s, u, P, X, RP, ref, ds):
    if P[P_ANY] != 0.0:  # a realism feature on (alloc/loops/realism.py)
        _derivative_real(t, s, u, P, X, RP, ref, ds)
        return
    phi = (1.0 - P[P_R]) * s[ALPHA]
    q1 = effective_q(s[W1], P)
    q2 = effective_q(s[W2], P)
    planar_motion(phi, q1, q2, s, P, ref, ds)
    _speed_rates(s, u, P, ds, False)


@inlined
def _speed_rates(s, u, P, ds, cap):
    """omega'' = u, the speed a double integrator that ``clamp`` stops at its limits
    (omega' held at 0 while u pushes outwards), omega' capped when ``cap``; alpha'' = u[2]."""
    clamp = P[P_SAT] == SAT_CLAMP
    wmax = P[P_WMAX]
    for i in range(2):
        w = s[W1 + i]
        dw = s[DW1 + i]
        dd = u[i]
        if clamp and w <= 0.0 and dw <= 0.0:
            dw = 0.0
            dd = max(dd, 0.0)
        elif clamp and w >= wmax and dw >= 0.0:
            dw = 0.0
            dd = min(dd, 0.0)
        if cap:
            dw = RL.capped_rate(dw, P)
        ds[W1 + i] = dw
        ds[DW1 + i] = dd
    ds[ALPHA] = s[DALPHA]
    ds[DALPHA] = u[2]


@inlined
def record(t, s, u, P, X, RP, ref, row):
    r1, r2 = RL.realised(s[W1], s[W2], s, X, P)
    row[5] = r1
    row[6] = r2
    row[7] = s[ALPHA]
    for i in range(3):
        row[11 + i] = u[i]
    row[14] = s[DW1]
    row[15] = s[DW2]
    row[16] = s[DALPHA]
    return effective_q(r1, P), effective_q(r2, P)


@hot
def measure(s, X, P, m):
    """What the controller measures: the realised speeds and their rates, plus noise."""
    RL.measure_propellers(s, X, P, m, W1, W2, ALPHA)
    if P[P_REAL] != 0.0:  # the rates take no noise: set after it, the same numbers
        m[DW1], m[DW2] = RL.realised_rates(s[DW1], s[DW2], s[W1], s[W2], s, X, P)


@inlined
def speeds(s, u, P):
    return s[W1], s[W2]


@inlined
def at_limit(s, u, P):
    return speed_at_limit(s[W1], P) or speed_at_limit(s[W2], P)


@inlined
def project(s, P):
    flush_denormals(s)
    if P[P_SAT] != SAT_CLAMP:
        return
    for i in range(2):
        if s[W1 + i] < 0.0:
            s[W1 + i] = 0.0
            if s[DW1 + i] < 0.0:
                s[DW1 + i] = 0.0
        elif s[W1 + i] > P[P_WMAX]:
            s[W1 + i] = P[P_WMAX]
            if s[DW1 + i] > 0.0:
                s[DW1 + i] = 0.0
