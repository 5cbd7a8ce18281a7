"""The compiled form of every reference: a Fourier series, evaluated up to a given order.

Parameter vector ``RP`` (from :meth:`Reference.kernel_parameters`)::

    RP[0] = K (harmonics), RP[1] = Omega, RP[2:4] = centre, RP[4] = winding w,
    RP[5] = d0, then 4 K coefficients (cos_x, sin_x, cos_y, sin_y per harmonic)

The harmonics' cos/sin come from the fundamental's by the angle-addition recurrence, so a
K-harmonic path costs one cos and one sin per evaluation, as the circle does.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import inlined

__all__ = ["pack", "evaluate", "direction", "turn_rate", "turn_accel", "angle", "N_HEAD"]

R_K, R_OMEGA, R_CX, R_CY, R_WIND, R_D0 = 0, 1, 2, 3, 4, 5
# The compiled loop's ``ref`` array has two rows more than the five derivatives: a memo of
# the mid line's (phi, cos phi, sin phi), which the loop's problem writes and its plant
# derivative at the same state reads instead of calling cos/sin again.
MEMO = 5
REF_ROWS = 7
N_HEAD = 6
TWO_PI = 2.0 * math.pi


def pack(omega: float, centre, coef, winding: int, d0: float) -> np.ndarray:
    coef = np.asarray(coef, dtype=float).reshape(-1, 4)
    RP = np.zeros(N_HEAD + coef.size)
    RP[R_K], RP[R_OMEGA] = coef.shape[0], omega
    RP[R_CX], RP[R_CY] = centre[0], centre[1]
    RP[R_WIND], RP[R_D0] = winding, d0
    RP[N_HEAD:] = coef.ravel()
    return RP


@inlined
def evaluate(RP, t, order, ref):
    """Fill ``ref[0..order]`` (rows: position, velocity, acceleration, jerk, snap)."""
    K = int(RP[R_K])
    W = RP[R_OMEGA]
    c1 = math.cos(W * t)
    s1 = math.sin(W * t)
    for r in range(order + 1):
        ref[r, 0] = 0.0
        ref[r, 1] = 0.0
    ref[0, 0] = RP[R_CX]
    ref[0, 1] = RP[R_CY]
    ck = c1
    sk = s1
    for k in range(K):
        kw = (k + 1) * W
        kw2 = kw * kw
        base = N_HEAD + 4 * k
        for col in range(2):
            a = RP[base + 2 * col]
            b = RP[base + 2 * col + 1]
            p = a * ck + b * sk
            q = b * ck - a * sk
            ref[0, col] += p
            ref[1, col] += kw * q
            ref[2, col] -= kw2 * p
            if order >= 3:
                ref[3, col] -= kw2 * kw * q
            if order >= 4:
                ref[4, col] += kw2 * kw2 * p
        if k + 1 < K:
            cn = ck * c1 - sk * s1
            sk = sk * c1 + ck * s1
            ck = cn


@inlined
def direction(ref):
    """Unit vector (cos beta, sin beta) of the reference acceleration."""
    ax = ref[2, 0]
    ay = ref[2, 1]
    n = math.sqrt(ax * ax + ay * ay)
    return ax / n, ay / n


@inlined
def turn_rate(ref):
    """beta' = (a x j) / |a|^2 (needs order >= 3)."""
    ax = ref[2, 0]
    ay = ref[2, 1]
    return (ax * ref[3, 1] - ay * ref[3, 0]) / (ax * ax + ay * ay)


@inlined
def turn_accel(ref, db):
    """beta'' = (a x s) / |a|^2 - 2 beta' (a . j) / |a|^2 (needs order 4)."""
    ax = ref[2, 0]
    ay = ref[2, 1]
    a2 = ax * ax + ay * ay
    return ((ax * ref[4, 1] - ay * ref[4, 0]) - 2.0 * db * (ax * ref[3, 0] + ay * ref[3, 1])) / a2


@inlined
def angle(RP, t, ref):
    """beta(t), continuous: w Omega t + d0 plus the wrapped remainder."""
    lin = RP[R_WIND] * RP[R_OMEGA] * t + RP[R_D0]
    x = math.atan2(ref[2, 1], ref[2, 0]) - lin
    return lin + x - TWO_PI * math.floor(x / TWO_PI + 0.5)
