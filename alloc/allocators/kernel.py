"""Compiled allocation kernels: one problem form, a method chosen by an integer id.

Every kernel solves (a special case of) QCAT's weighted least squares

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi

for a 2 x n effectiveness B (n = 2 or 3).  ``u_p`` is the loop's split-holding preference
when the method honours it, zero otherwise.  The kernels write into preallocated arrays and
return a status code, so that the simulator's hot path allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from .._jit import hot

# method ids (the registry maps names to these)
PINV, WPINV, NULLSPACE, RPI, QP, GAIT = 0, 1, 2, 3, 4, 5

# status codes, in increasing gravity
OK, AT_BOUND, FALLBACK, SINGULAR, NONFINITE = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "at_bound", "fallback", "singular", "nonfinite")

# layout of the allocator parameter vector AP
A_EPS = 0          # eps of the problem form (qp)
A_WU = 1           # W_u diagonal, 3 entries (1, 2, 3)
A_WV = 4           # W_v diagonal, 2 entries (4, 5)
A_PREF = 6         # 1.0: use the loop's u_pref, 0.0: u_p = 0
A_SING_TOL = 7     # relative determinant below which B B^T counts as singular
A_MAX_ITER = 8     # active-set iteration cap
N_APARAMS = 9

# integer workspace: the qp working set (0 free, -1 at lo, +1 at hi) per input
IW_SET = 0
N_IWORK = 4


@hot
def _finite2(nu):
    return math.isfinite(nu[0]) and math.isfinite(nu[1])


@hot
def weighted_pinv(n, B, nu, AP, weighted, up, use_pref, tol, u):
    """u = u_p + W^-2 B^T (B W^-2 B^T)^-1 (nu - B u_p); returns OK or SINGULAR.

    With W = I and u_p = 0 this is the paper's pinv (eq. 12); with u_p it is pinv plus the
    null-space term (I - B^+ B) u_p.  Weights are read from AP when ``weighted``.
    """
    r0 = nu[0]
    r1 = nu[1]
    if use_pref:
        for j in range(n):
            r0 -= B[0, j] * up[j]
            r1 -= B[1, j] * up[j]
    g00 = 0.0
    g01 = 0.0
    g11 = 0.0
    for j in range(n):
        iw = 1.0
        if weighted:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
        g00 += B[0, j] * B[0, j] * iw
        g01 += B[0, j] * B[1, j] * iw
        g11 += B[1, j] * B[1, j] * iw
    det = g00 * g11 - g01 * g01
    tr = g00 + g11
    if not (det > tol * tr * tr) or not math.isfinite(det):
        for j in range(n):
            u[j] = 0.0
        return SINGULAR
    y0 = (g11 * r0 - g01 * r1) / det
    y1 = (g00 * r1 - g01 * r0) / det
    for j in range(n):
        iw = 1.0
        if weighted:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
        u[j] = (B[0, j] * y0 + B[1, j] * y1) * iw
        if use_pref:
            u[j] += up[j]
    return OK


@hot
def gait_schedule(n, B, nu, up, tol, u):
    """Tilt rate prescribed (u[2] = u_p[2]); the square 2 x 2 system solved for the rest."""
    if n == 2:
        u[2] = 0.0
    else:
        u[2] = up[2]
    r0 = nu[0] - (B[0, 2] * u[2] if n == 3 else 0.0)
    r1 = nu[1] - (B[1, 2] * u[2] if n == 3 else 0.0)
    det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
    scale = B[0, 0] * B[0, 0] + B[1, 0] * B[1, 0] + B[0, 1] * B[0, 1] + B[1, 1] * B[1, 1]
    if not (abs(det) > math.sqrt(tol) * scale):
        return SINGULAR
    u[0] = (B[1, 1] * r0 - B[0, 1] * r1) / det
    u[1] = (B[0, 0] * r1 - B[1, 0] * r0) / det
    return OK


@hot
def allocate(method, n, B, nu, lo, hi, up, AP, ws, iws, u):
    """Dispatch to the method's kernel; fill u[:n] and return a status code."""
    if not _finite2(nu):
        for j in range(n):
            u[j] = min(max(0.0, lo[j]), hi[j]) if lo[j] <= hi[j] else 0.0
        return NONFINITE
    tol = AP[A_SING_TOL]
    use_pref = AP[A_PREF] != 0.0 or method == NULLSPACE
    if method == PINV or method == WPINV or method == NULLSPACE:
        return weighted_pinv(n, B, nu, AP, method != PINV, up, use_pref, tol, u)
    if method == GAIT:
        st = gait_schedule(n, B, nu, up, tol, u)
        ok = st == OK
        for j in range(2):
            if ok and (u[j] < lo[j] or u[j] > hi[j]):
                ok = False
        if not ok:
            # The scheduled tilt would need a propeller past its limit (or one has stopped):
            # free the tilt for this call -- the null-space solution -- and say so.
            st2 = weighted_pinv(n, B, nu, AP, False, up, True, tol, u)
            return SINGULAR if st2 == SINGULAR else FALLBACK
        return st
    return SINGULAR  # unknown method id: refuse rather than guess


def default_parameters() -> np.ndarray:
    AP = np.zeros(N_APARAMS)
    AP[A_EPS] = 1e-6
    AP[A_WU:A_WU + 3] = 1.0
    AP[A_WV:A_WV + 2] = 1.0
    AP[A_PREF] = 0.0
    AP[A_SING_TOL] = 1e-12
    AP[A_MAX_ITER] = 50
    return AP
