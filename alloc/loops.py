"""The three feedback-linearisation loops of the paper (design section 3).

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
gait  q = (w1^2, w2^2)         a = (1/m) R(Omega t) J q     x y vx vy (eq. 18-20)
fl4   (w1'', w2'', alpha'')    snap = M + B u (eq. 21-29)   x y vx vy w1 w2 w1' w2' a a'
====  =======================  ===========================  =============================

Bounds from the limits ``omega_min <= omega <= omega_max`` (``gamma`` = ``limits.rate_gain``):

* fl3: ``-gamma (w - w_min) <= w' <= gamma (w_max - w)``: a first-order approach that can
  reach the limit but not cross it; ``|alpha'| <= limits.tilt_rate``.
* fl4: the second-order form ``w'' >= -2 gamma w' - gamma^2 (w - w_min)`` (and its mirror at
  ``w_max``), a critically damped approach; ``|alpha''| <= limits.tilt_rate``.
* gait: ``w_min^2 <= q <= w_max^2`` directly.

The split-holding preference: ``beta`` is the direction of the reference acceleration (the
direction to the circle's centre).  fl3 prefers ``alpha' = (beta' + k_h1 wrap(beta - phi)) /
(1 - r)`` and ``w1' = -w2' = -k_h1 (w1 - w2) / 2``; fl4 the second-order version with gains
(``controller.hold_gain``, ``controller.hold_gain2``).  Allocators that honour ``u_pref``
(``nullspace``, ``gait``) use it to remove the state drift; ``pinv`` ignores it.

The numerical kernels are compiled with numba and take the scenario as a flat parameter
vector whose layout is fixed by the ``P_*`` indices below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import hot

__all__ = ["Loop", "LOOPS", "get_loop", "FL3", "GAIT", "FL4", "SATURATION_MODELS"]

# --- layout of the parameter vector P ------------------------------------------------------
P_MASS, P_KF, P_THETA, P_R = 0, 1, 2, 3
P_RADIUS, P_OMEGA = 4, 5
P_K1, P_K2, P_K3, P_K4 = 6, 7, 8, 9
P_WMIN, P_WMAX, P_GAMMA, P_SAT, P_EQ27 = 10, 11, 12, 13, 14
P_HOLD1, P_HOLD2, P_TILT_RATE = 15, 16, 17
P_CTH, P_STH = 18, 19  # cos(theta), sin(theta), precomputed for the hot path
N_PARAMS = 20

FL3, GAIT, FL4 = 0, 1, 2
SAT_NONE, SAT_CLAMP, SAT_CLIP = 0, 1, 2
SATURATION_MODELS = {"none": SAT_NONE, "clamp": SAT_CLAMP, "clip": SAT_CLIP}


@dataclass(frozen=True)
class Loop:
    """Static description of one loop: its state, its inputs and its order."""

    name: str
    code: int
    order: int  # relative degree of the position: 3, 2 or 4
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    n_gains: int
    description: str

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def n_input(self) -> int:
        return len(self.input_names)


LOOPS = {
    "fl3": Loop("fl3", FL3, 3, ("x", "y", "vx", "vy", "omega1", "omega2", "alpha"),
                ("domega1", "domega2", "dalpha"), 3,
                "third-derivative FL, inputs (omega1', omega2', alpha') (paper eq. 7-14)"),
    "gait": Loop("gait", GAIT, 2, ("x", "y", "vx", "vy"), ("q1_cmd", "q2_cmd"), 2,
                 "gait plan, alpha = Omega t/(1-r) prescribed, inputs omega^2 (paper eq. 18-20)"),
    "fl4": Loop("fl4", FL4, 4,
                ("x", "y", "vx", "vy", "omega1", "omega2", "domega1", "domega2", "alpha", "dalpha"),
                ("ddomega1", "ddomega2", "ddalpha"), 4,
                "fourth-derivative FL, inputs (omega1'', omega2'', alpha'') (paper eq. 21-29)"),
}


def get_loop(name: str) -> Loop:
    from .errors import ConfigError

    try:
        return LOOPS[name]
    except KeyError:
        raise ConfigError(f"unknown loop {name!r}; accepted: {', '.join(LOOPS)}") from None


# --- compiled pieces ----------------------------------------------------------------------

@hot
def reference(t, P, ref):
    """Fill ref (5x2) with position, velocity, acceleration, jerk, snap of the circle."""
    R = P[P_RADIUS]
    W = P[P_OMEGA]
    c = math.cos(W * t)
    s = math.sin(W * t)
    ref[0, 0] = R - R * c
    ref[0, 1] = -R * s
    ref[1, 0] = R * W * s
    ref[1, 1] = -R * W * c
    ref[2, 0] = R * W * W * c
    ref[2, 1] = R * W * W * s
    ref[3, 0] = -R * W * W * W * s
    ref[3, 1] = R * W * W * W * c
    ref[4, 0] = -R * W * W * W * W * c
    ref[4, 1] = -R * W * W * W * W * s
    return c, s


@hot
def _thrust_columns(cphi, sphi, P):
    """(1/m) R(phi) J_theta e_i: the acceleration per unit q_i, along phi +- theta."""
    k = P[P_KF] / P[P_MASS]
    ct = P[P_CTH]
    st = P[P_STH]
    return (k * (cphi * ct - sphi * st), k * (sphi * ct + cphi * st),
            k * (cphi * ct + sphi * st), k * (sphi * ct - cphi * st))


@hot
def build_problem(loop, t, s, P, ref, B, nu, lo, hi, upref):
    """Fill the allocation problem for ``loop`` at (t, s); return the number of inputs."""
    # On the circle the direction to the centre is beta = Omega t: beta' = Omega, beta'' = 0.
    cb, sb = reference(t, P, ref)
    dbeta = P[P_OMEGA]
    ddbeta = 0.0
    one_r = 1.0 - P[P_R]
    inf = np.inf
    if loop == GAIT:
        c1x, c1y, c2x, c2y = _thrust_columns(cb, sb, P)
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
            upref[i] = 0.0
        return 2

    w1 = s[4]
    w2 = s[5]
    if loop == FL3:
        alpha = s[6]
    else:
        alpha = s[8]
    phi = one_r * alpha
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    c1x, c1y, c2x, c2y = _thrust_columns(cphi, sphi, P)
    q1 = w1 * w1
    q2 = w2 * w2
    ax = c1x * q1 + c2x * q2
    ay = c1y * q1 + c2y * q2
    B[0, 0] = 2.0 * w1 * c1x
    B[1, 0] = 2.0 * w1 * c1y
    B[0, 1] = 2.0 * w2 * c2x
    B[1, 1] = 2.0 * w2 * c2y
    # d/dalpha of R(phi) J q = (1 - r) perp(a); the paper's eq. 27 drops the (1 - r).
    tilt = one_r
    if loop == FL4 and P[P_EQ27] != 0.0:
        tilt = 1.0
    B[0, 2] = -tilt * ay
    B[1, 2] = tilt * ax
    wmin = P[P_WMIN]
    wmax = P[P_WMAX]
    g = P[P_GAMMA]
    e_phi = math.atan2(sb * cphi - cb * sphi, cb * cphi + sb * sphi)  # wrap(beta - phi)
    if loop == FL3:
        k1, k2, k3 = P[P_K1], P[P_K2], P[P_K3]
        for i in range(2):
            nu[i] = (ref[3, i] + k1 * (ref[2, i] - (ax if i == 0 else ay))
                     + k2 * (ref[1, i] - s[2 + i]) + k3 * (ref[0, i] - s[i]))
        lo[0] = -g * (w1 - wmin)
        lo[1] = -g * (w2 - wmin)
        hi[0] = g * (wmax - w1) if wmax < inf else inf
        hi[1] = g * (wmax - w2) if wmax < inf else inf
        # Null-space motion is mostly propeller speed (the tilt column is ~30x longer than the
        # speed columns), so the preference damps omega1 - omega2 as well as steering phi.
        h1 = P[P_HOLD1]
        upref[0] = -0.5 * h1 * (w1 - w2)
        upref[1] = 0.5 * h1 * (w1 - w2)
        upref[2] = (dbeta + h1 * e_phi) / one_r
    else:
        dw1 = s[6]
        dw2 = s[7]
        dphi = one_r * s[9]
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
        lo[0] = -2.0 * g * dw1 - g * g * (w1 - wmin)
        lo[1] = -2.0 * g * dw2 - g * g * (w2 - wmin)
        hi[0] = -2.0 * g * dw1 + g * g * (wmax - w1) if wmax < inf else inf
        hi[1] = -2.0 * g * dw2 + g * g * (wmax - w2) if wmax < inf else inf
        h1, h2 = P[P_HOLD1], P[P_HOLD2]
        upref[0] = -0.5 * (h1 * (dw1 - dw2) + h2 * (w1 - w2))
        upref[1] = 0.5 * (h1 * (dw1 - dw2) + h2 * (w1 - w2))
        upref[2] = (ddbeta + h1 * (dbeta - dphi) + h2 * e_phi) / one_r
    lo[2] = -P[P_TILT_RATE]
    hi[2] = P[P_TILT_RATE]
    return 3


@hot
def _effective_q(w, P):
    """Squared speed the propeller really produces under the plant's saturation model."""
    sat = P[P_SAT]
    if sat == SAT_CLIP:
        w = min(max(w, 0.0), P[P_WMAX])
    return w * w


@hot
def realised_q(q, P):
    """Gait loop: the omega^2 a propeller really produces for the commanded q -- no negative
    thrust, nor more than omega_max^2, unless the plant model is ``none``."""
    if P[P_SAT] == SAT_NONE:
        return q
    return min(max(q, 0.0), P[P_WMAX] * P[P_WMAX])


@hot
def plant(loop, t, s, u, P, ds):
    """State derivative of the plant under the inputs u (design section 4)."""
    one_r = 1.0 - P[P_R]
    ds[0] = s[2]
    ds[1] = s[3]
    if loop == GAIT:
        phi = P[P_OMEGA] * t
        q1 = realised_q(u[0], P)
        q2 = realised_q(u[1], P)
    else:
        w1 = s[4]
        w2 = s[5]
        phi = one_r * (s[6] if loop == FL3 else s[8])
        q1 = _effective_q(w1, P)
        q2 = _effective_q(w2, P)
    c1x, c1y, c2x, c2y = _thrust_columns(math.cos(phi), math.sin(phi), P)
    ds[2] = c1x * q1 + c2x * q2
    ds[3] = c1y * q1 + c2y * q2
    if loop == GAIT:
        return
    clamp = P[P_SAT] == SAT_CLAMP
    wmin_p = 0.0
    wmax_p = P[P_WMAX]
    if loop == FL3:
        for i in range(2):
            d = u[i]
            if clamp and ((s[4 + i] <= wmin_p and d < 0.0) or (s[4 + i] >= wmax_p and d > 0.0)):
                d = 0.0  # limited integrator: the propeller stops at its limit
            ds[4 + i] = d
        ds[6] = u[2]
    else:
        for i in range(2):
            w = s[4 + i]
            dw = s[6 + i]
            dd = u[i]
            if clamp and w <= wmin_p and dw <= 0.0:
                dw = 0.0
                dd = max(dd, 0.0)
            elif clamp and w >= wmax_p and dw >= 0.0:
                dw = 0.0
                dd = min(dd, 0.0)
            ds[4 + i] = dw
            ds[6 + i] = dd
        ds[8] = s[9]
        ds[9] = u[2]


@hot
def project(loop, s, P):
    """After a step, put a clamped propeller back on its limit (a limited integrator).

    Also flushes sub-1e-150 values to zero: a state decaying onto a bound (qp's rate bound
    approaches omega_min exponentially) would otherwise sink into denormal numbers, which
    slow every operation on them by two orders of magnitude.
    """
    for j in range(s.shape[0]):
        if abs(s[j]) < 1e-150:
            s[j] = 0.0
    if loop == GAIT or P[P_SAT] != SAT_CLAMP:
        return
    for i in range(2):
        if s[4 + i] < 0.0:
            s[4 + i] = 0.0
            if loop == FL4 and s[6 + i] < 0.0:
                s[6 + i] = 0.0
        elif s[4 + i] > P[P_WMAX]:
            s[4 + i] = P[P_WMAX]
            if loop == FL4 and s[6 + i] > 0.0:
                s[6 + i] = 0.0
