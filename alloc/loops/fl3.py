"""Third-derivative feedback linearisation (paper section 3.1, eq. 7-14).

State ``x y vx vy omega1 omega2 alpha``; inputs ``u = (omega1', omega2', alpha')`` with
``jerk = B u``::

    B = [2 w1 c1 | 2 w2 c2 | (1 - r) perp(a)],   a = c1 q1 + c2 q2

where ``c_i = (1/m) R(phi) J_theta e_i`` and ``phi = (1 - r) alpha``.  The controller computes
``a`` from its model and the measured omega, alpha (no acceleration sensor), and
``nu = j_r + k1 (a_r - a) + k2 (v_r - v) + k3 (p_r - p)``.

Bounds from ``omega_min <= omega <= omega_max`` (``gamma`` = ``limits.rate_gain``):
``-gamma (w - w_min) <= w' <= gamma (w_max - w)`` -- a first-order approach that can reach
the limit but not cross it -- and ``|alpha'| <= limits.tilt_rate``.

The split-holding preference (``beta`` the direction of the reference acceleration)::

    alpha' = (beta' + k_h wrap(beta - phi)) / (1 - r),   w1' = -w2' = -k_h (w1 - w2) / 2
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
    P_GAMMA,
    P_HOLD1,
    P_K1,
    P_K2,
    P_K3,
    P_MAX_RATE,
    P_MOTOR,
    P_PR,
    P_R,
    P_SAT,
    P_TILT_RATE,
    P_WMAX,
    P_WMIN,
    SAT_CLAMP,
)

CODE = 0
FL3_SPEC = register_loop(LoopSpec(
    module=__name__, name="fl3", code=CODE, order=3,
    state_names=("x", "y", "vx", "vy", "omega1", "omega2", "alpha"),
    input_names=("domega1", "domega2", "dalpha"),
    extra_columns=(),
    initial_keys=("position", "velocity", "omega", "alpha"),
    reference_order=3, tilt_scheduled=False, split_order=1,
    description="third-derivative FL, inputs (omega1', omega2', alpha') (paper eq. 7-14)"))


def pack(scenario) -> np.ndarray:
    """The parameter vector FL3's kernels read: the shared entries, the three gains, the rate
    bounds and the null-space hold gain (``controller.hold_gain``)."""
    P = PV.pack_shared(scenario, PV.new_vector())
    PV.pack_gains(scenario, P)
    PV.pack_rate_limits(scenario, P)
    P[P_HOLD1] = scenario.data["controller"]["hold_gain"]
    return RL.pack_realism(scenario, P)

W1, W2, ALPHA = 4, 5, 6


@inlined
def build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref):
    RK.evaluate(RP, t, 3, ref)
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
    # d/dalpha of R(phi) J q = (1 - r) perp(a)
    B[0, 2] = -one_r * ay
    B[1, 2] = one_r * ax
    k1, k2, k3 = P[P_K1], P[P_K2], P[P_K3]
    nu[0] = ref[3, 0] + k1 * (ref[2, 0] - ax) + k2 * (ref[1, 0] - s[2]) + k3 * (ref[0, 0] - s[0])
    nu[1] = ref[3, 1] + k1 * (ref[2, 1] - ay) + k2 * (ref[1, 1] - s[3]) + k3 * (ref[0, 1] - s[1])
    wmin = P[P_WMIN]
    wmax = P[P_WMAX]
    g = P[P_GAMMA]
    lo[0] = -g * (w1 - wmin)
    lo[1] = -g * (w2 - wmin)
    hi[0] = g * (wmax - w1) if wmax < np.inf else np.inf
    hi[1] = g * (wmax - w2) if wmax < np.inf else np.inf
    lo[2] = -P[P_TILT_RATE]
    hi[2] = P[P_TILT_RATE]
    if real:
        cap = P[P_MAX_RATE]
        if cap < np.inf:  # the motors' rate cap is a bound on the input omega'
            for i in range(2):
                lo[i] = max(lo[i], -cap)
                hi[i] = min(hi[i], cap)
        RL.pin_faulted(X, B, lo, hi)
    if need_pref:
        # Null-space motion is mostly propeller speed (the tilt column is ~30x longer than the
        # speed columns), so the preference damps omega1 - omega2 as well as steering phi.
        cb, sb = RK.direction(ref)
        e_phi = math.atan2(sb * cphi - cb * sphi, cb * cphi + sb * sphi)  # wrap(beta - phi)
        h1 = P[P_HOLD1]
        up[0] = -0.5 * h1 * (w1 - w2)
        up[1] = 0.5 * h1 * (w1 - w2)
        up[2] = (RK.turn_rate(ref) + h1 * e_phi) / one_r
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
    """omega' = u (a limited integrator under ``clamp``: it stops at its limit), capped
    when ``cap``; alpha' = u[2]."""
    clamp = P[P_SAT] == SAT_CLAMP
    wmax = P[P_WMAX]
    for i in range(2):
        d = u[i]
        w = s[W1 + i]
        if clamp and ((w <= 0.0 and d < 0.0) or (w >= wmax and d > 0.0)):
            d = 0.0
        if cap:
            d = RL.capped_rate(d, P)
        ds[W1 + i] = d
    ds[ALPHA] = u[2]


@inlined
def record(t, s, u, P, X, RP, ref, row):
    """Realised omega1, omega2, alpha into row[5:8], the inputs from row[11]; returns the
    realised q."""
    w1, w2 = RL.realised(s[W1], s[W2], s, X, P)
    row[5] = w1
    row[6] = w2
    row[7] = s[ALPHA]
    for i in range(3):
        row[11 + i] = u[i]
    return effective_q(w1, P), effective_q(w2, P)


@hot
def measure(s, X, P, m):
    """What the controller measures: the realised speeds, plus noise."""
    RL.measure_propellers(s, X, P, m, W1, W2, ALPHA)


@inlined
def speeds(s, u, P):
    """The propeller speeds (for the time at a limit and the smallest omega)."""
    return s[W1], s[W2]


@inlined
def at_limit(s, u, P):
    return speed_at_limit(s[W1], P) or speed_at_limit(s[W2], P)


@inlined
def project(s, P):
    """After a step, put a clamped propeller back on its limit (a limited integrator)."""
    flush_denormals(s)
    if P[P_SAT] != SAT_CLAMP:
        return
    for i in range(2):
        if s[W1 + i] < 0.0:
            s[W1 + i] = 0.0
        elif s[W1 + i] > P[P_WMAX]:
            s[W1 + i] = P[P_WMAX]
