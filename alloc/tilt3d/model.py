"""The 3-D rigid body with rotors, compiled: its wrench, the affine form of the loop, the plant.

State ``s`` (design section 10): position p (3), velocity v (3), the attitude as a unit
quaternion q = (w, x, y, z) rotating body to world (4), the body rate w_B (3), then the
actuator state: the signed squared speeds w (one per rotor) and the tilts alpha (one per
tilting rotor).  Inputs ``u = (w', alpha')``.

Both outputs are affine in u (the paper's dynamic extension, in 3-D)::

    p'''  = A_p + J_p u,  A_p = R (w_B x F) / m,  J_p = R [dF/dw, dF/dalpha] / m
    w_B'' = A_w + J_w u,  A_w = -I^-1 (w_B' x I w_B + w_B x I w_B'),
                          J_w = I^-1 [dtau/dw, dtau/dalpha]

with F, tau the body-frame force and torque of the rotors, w_B' = I^-1 (tau - w_B x I w_B),
and d u_i / d alpha_i = a_i x u_i (Rodrigues).  ``controller.feedforward = "shen"`` sets
A_w = 0, as Shen's simulator does.  The parameter vector ``P`` (layout ``Q_*`` below, packed by
:func:`pack`) holds the geometry: per rotor its position, axis, tilt axis, K_F, K_M and spin.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import hot, inlined
from .geometry import GRAVITY, MAX_ROTORS, Geometry

__all__ = ["pack", "state_size", "hover_state", "affine_terms", "rotor_wrench", "work_d",
           "S_P", "S_V", "S_Q", "S_WB", "S_W", "N_P"]

# --- the parameter vector ------------------------------------------------------------------
Q_MASS, Q_G, Q_I, Q_IINV = 0, 1, 2, 11           # I and I^-1 row-major, 9 each
Q_NROT, Q_NTILT = 20, 21
Q_K, Q_C = 22, 25                                 # position gains k1..k3, attitude c1..c3
Q_HOLD, Q_SHEN, Q_GAMMA = 28, 29, 30
Q_WMIN, Q_WMAX, Q_TMAX, Q_TRATE = 31, 32, 33, 34  # omega_min^2, omega_max^2, |alpha|, |alpha'|
Q_WHOVER = 35                                     # mean hover w (the adaptive step's scale)
Q_ROT0, ROT_STRIDE = 40, 14
R_POS, R_AXIS, R_TILT, R_TILTS, R_KF, R_KM, R_SPIN, R_TIDX = 0, 3, 6, 9, 10, 11, 12, 13
N_P = Q_ROT0 + ROT_STRIDE * MAX_ROTORS

# --- the state layout ----------------------------------------------------------------------
S_P, S_V, S_Q, S_WB, S_W = 0, 3, 6, 10, 13


def state_size(geo: Geometry) -> int:
    return S_W + geo.n_rotors + geo.n_tilts


def pack(geo: Geometry, controller: dict[str, Any], limits: dict[str, Any]) -> np.ndarray:
    """The kernels' parameter vector of a geometry, its controller and its limits."""
    P = np.zeros(N_P)
    P[Q_MASS], P[Q_G] = geo.mass, GRAVITY
    P[Q_I:Q_I + 9] = geo.inertia.ravel()
    P[Q_IINV:Q_IINV + 9] = np.linalg.inv(geo.inertia).ravel()
    P[Q_NROT], P[Q_NTILT] = geo.n_rotors, geo.n_tilts
    P[Q_K:Q_K + 3] = controller["gains"]
    P[Q_C:Q_C + 3] = controller["attitude_gains"]
    P[Q_HOLD] = controller["hold_gain"]
    P[Q_SHEN] = 1.0 if controller["feedforward"] == "shen" else 0.0
    P[Q_GAMMA] = limits["rate_gain"]
    P[Q_WMIN] = limits["omega_min"] ** 2
    P[Q_WMAX] = limits["omega_max"] ** 2
    P[Q_TMAX], P[Q_TRATE] = limits["tilt_max"], limits["tilt_rate"]
    P[Q_WHOVER] = float(np.mean(geo.hover_or_ones()))
    k = 0
    for i, r in enumerate(geo.rotors):
        b = Q_ROT0 + ROT_STRIDE * i
        P[b + R_POS:b + R_POS + 3] = r.position
        P[b + R_AXIS:b + R_AXIS + 3] = r.axis
        if r.tilts:
            P[b + R_TILT:b + R_TILT + 3] = r.tilt_axis
            P[b + R_TILTS] = 1.0
            P[b + R_TIDX] = k
            k += 1
        else:
            P[b + R_TIDX] = -1.0
        P[b + R_KF], P[b + R_KM], P[b + R_SPIN] = r.k_f, r.k_m, r.spin
    return P


def hover_state(geo: Geometry, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)
                ) -> np.ndarray:
    """Level, at rest at ``position``, hover actuator state (alpha = 0)."""
    s = np.zeros(state_size(geo))
    s[S_P:S_P + 3] = position
    s[S_V:S_V + 3] = velocity
    s[S_Q] = 1.0
    s[S_W:S_W + geo.n_rotors] = geo.hover()
    return s


# --- compiled pieces -----------------------------------------------------------------------

@inlined
def rotation_of(s, R):
    """R (3 x 3, body to world) of the state's quaternion, normalised on the way."""
    w = s[S_Q]
    x = s[S_Q + 1]
    y = s[S_Q + 2]
    z = s[S_Q + 3]
    k = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w *= k
    x *= k
    y *= k
    z *= k
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


#: D's columns past the directions: the tilt whose cos and sin D holds (:func:`rotor_directions`)
D_ALPHA, D_COS, D_SIN, D_COLS = 6, 7, 8, 9
_NEAR = 1e-3  # |alpha - D_ALPHA| below this: cos and sin by the angle-addition formula


@inlined
def rotor_directions(P, s, D):
    """D[i, 0:3] = u_i(alpha_i), D[i, 3:6] = a_i x u_i (zero for a fixed rotor).

    D[i, 6:9] keeps (alpha, cos alpha, sin alpha) of the last tilt whose cos and sin were
    called for (a new D must start at (0, 1, 0): :func:`work_d`).  A stage's tilt is within
    ``_NEAR`` of it on almost every stage (an ode3 step moves it by dt alpha'), so cos and
    sin come from the angle-addition formula with delta's Taylor series, whose truncation
    (delta^8 / 8!, delta^7 / 7!) is below 1e-28 there: the 8 calls were ~15 % of a stage."""
    N = int(P[Q_NROT])
    for i in range(N):
        b = Q_ROT0 + ROT_STRIDE * i
        nx = P[b + R_AXIS]
        ny = P[b + R_AXIS + 1]
        nz = P[b + R_AXIS + 2]
        if P[b + R_TILTS] != 0.0:
            ax = P[b + R_TILT]
            ay = P[b + R_TILT + 1]
            az = P[b + R_TILT + 2]
            al = s[S_W + N + int(P[b + R_TIDX])]
            d = al - D[i, D_ALPHA]
            if abs(d) < _NEAR:
                d2 = d * d
                cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)))
                sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)))
                c = D[i, D_COS] * cd - D[i, D_SIN] * sd
                sn = D[i, D_SIN] * cd + D[i, D_COS] * sd
            else:
                c = math.cos(al)
                sn = math.sin(al)
                D[i, D_ALPHA] = al
                D[i, D_COS] = c
                D[i, D_SIN] = sn
            dot = (ax * nx + ay * ny + az * nz) * (1.0 - c)
            # Rodrigues: n cos + (a x n) sin + a (a . n)(1 - cos)
            ux = nx * c + (ay * nz - az * ny) * sn + ax * dot
            uy = ny * c + (az * nx - ax * nz) * sn + ay * dot
            uz = nz * c + (ax * ny - ay * nx) * sn + az * dot
            D[i, 3] = ay * uz - az * uy
            D[i, 4] = az * ux - ax * uz
            D[i, 5] = ax * uy - ay * ux
        else:
            ux = nx
            uy = ny
            uz = nz
            D[i, 3] = 0.0
            D[i, 4] = 0.0
            D[i, 5] = 0.0
        D[i, 0] = ux
        D[i, 1] = uy
        D[i, 2] = uz


@inlined
def body_wrench(P, s, D, FT):
    """FT[0:3] = F, FT[3:6] = tau in the body frame (directions D from rotor_directions)."""
    N = int(P[Q_NROT])
    for j in range(6):
        FT[j] = 0.0
    for i in range(N):
        b = Q_ROT0 + ROT_STRIDE * i
        w = s[S_W + i]
        kw = P[b + R_KF] * w
        mw = P[b + R_KM] * P[b + R_SPIN] * w
        fx = kw * D[i, 0]
        fy = kw * D[i, 1]
        fz = kw * D[i, 2]
        rx = P[b + R_POS]
        ry = P[b + R_POS + 1]
        rz = P[b + R_POS + 2]
        FT[0] += fx
        FT[1] += fy
        FT[2] += fz
        FT[3] += ry * fz - rz * fy - mw * D[i, 0]
        FT[4] += rz * fx - rx * fz - mw * D[i, 1]
        FT[5] += rx * fy - ry * fx - mw * D[i, 2]


@inlined
def _imul(P, off, x, y, z):
    """(3 x 3 matrix at P[off:off+9]) @ (x, y, z)."""
    return (P[off] * x + P[off + 1] * y + P[off + 2] * z,
            P[off + 3] * x + P[off + 4] * y + P[off + 5] * z,
            P[off + 6] * x + P[off + 7] * y + P[off + 8] * z)


@inlined
def body_acceleration(P, s, FT):
    """w_B' = I^-1 (tau - w_B x I w_B)."""
    p = s[S_WB]
    q = s[S_WB + 1]
    r = s[S_WB + 2]
    Ix, Iy, Iz = _imul(P, Q_I, p, q, r)
    return _imul(P, Q_IINV, FT[3] - (q * Iz - r * Iy), FT[4] - (r * Ix - p * Iz),
                 FT[5] - (p * Iy - q * Ix))


@inlined
def _column(Rm, Iv, im, B, j, bx, by, bz, tx, ty, tz):
    """Column j of J from a body force (bx, by, bz) and torque (tx, ty, tz) per unit input;
    ``Rm`` and ``Iv`` are R and I^-1 row-major as scalars, ``im`` = 1 / m (read once per
    stage: B's stores could alias R and P, so the compiler reloaded them for every column)."""
    B[0, j] = im * (Rm[0] * bx + Rm[1] * by + Rm[2] * bz)
    B[1, j] = im * (Rm[3] * bx + Rm[4] * by + Rm[5] * bz)
    B[2, j] = im * (Rm[6] * bx + Rm[7] * by + Rm[8] * bz)
    B[3, j] = Iv[0] * tx + Iv[1] * ty + Iv[2] * tz
    B[4, j] = Iv[3] * tx + Iv[4] * ty + Iv[5] * tz
    B[5, j] = Iv[6] * tx + Iv[7] * ty + Iv[8] * tz


@inlined
def affine(P, s, R, D, FT, B, A):
    """J into B[:, :n] and A (6) at state s; also R, D and FT (the wrench).  Returns
    (n, w_B' components) for the caller's virtual command."""
    N = int(P[Q_NROT])
    rotation_of(s, R)
    rotor_directions(P, s, D)
    body_wrench(P, s, D, FT)
    Rm = (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2])
    Iv = (P[Q_IINV], P[Q_IINV + 1], P[Q_IINV + 2], P[Q_IINV + 3], P[Q_IINV + 4],
          P[Q_IINV + 5], P[Q_IINV + 6], P[Q_IINV + 7], P[Q_IINV + 8])
    im = 1.0 / P[Q_MASS]
    for i in range(N):
        b = Q_ROT0 + ROT_STRIDE * i
        kf = P[b + R_KF]
        km = P[b + R_KM] * P[b + R_SPIN]
        rx = P[b + R_POS]
        ry = P[b + R_POS + 1]
        rz = P[b + R_POS + 2]
        for part in range(2):  # d/dw_i, then d/dalpha_i (w_i a_i x u_i)
            if part == 1 and P[b + R_TILTS] == 0.0:
                break
            o = 3 * part
            sc = 1.0 if part == 0 else s[S_W + i]
            ux = sc * D[i, o]
            uy = sc * D[i, o + 1]
            uz = sc * D[i, o + 2]
            fx = kf * ux
            fy = kf * uy
            fz = kf * uz
            j = i if part == 0 else N + int(P[b + R_TIDX])
            _column(Rm, Iv, im, B, j, fx, fy, fz, ry * fz - rz * fy - km * ux,
                    rz * fx - rx * fz - km * uy, rx * fy - ry * fx - km * uz)
    p = s[S_WB]
    q = s[S_WB + 1]
    r = s[S_WB + 2]
    # A_p = R (w_B x F) / m
    cx = q * FT[2] - r * FT[1]
    cy = r * FT[0] - p * FT[2]
    cz = p * FT[1] - q * FT[0]
    A[0] = im * (R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz)
    A[1] = im * (R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz)
    A[2] = im * (R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz)
    dp, dq, dr = body_acceleration(P, s, FT)
    if P[Q_SHEN] != 0.0:
        A[3] = 0.0
        A[4] = 0.0
        A[5] = 0.0
    else:  # the gyroscopic derivative: -I^-1 (w' x I w + w x I w')
        Ix, Iy, Iz = _imul(P, Q_I, p, q, r)
        Jx, Jy, Jz = _imul(P, Q_I, dp, dq, dr)
        gx = dq * Iz - dr * Iy + q * Jz - r * Jy
        gy = dr * Ix - dp * Iz + r * Jx - p * Jz
        gz = dp * Iy - dq * Ix + p * Jy - q * Jx
        a, b, c = _imul(P, Q_IINV, gx, gy, gz)
        A[3] = -a
        A[4] = -b
        A[5] = -c
    return N + int(P[Q_NTILT]), dp, dq, dr


@inlined
def derivative(s, u, P, R, D, FT, fresh, ds):
    """ds of the plant under inputs u; ``fresh``: R, D, FT already hold this state's."""
    N = int(P[Q_NROT])
    K = int(P[Q_NTILT])
    if not fresh:
        rotation_of(s, R)
        rotor_directions(P, s, D)
        body_wrench(P, s, D, FT)
    im = 1.0 / P[Q_MASS]
    for j in range(3):
        ds[S_P + j] = s[S_V + j]
        ds[S_V + j] = im * (R[j, 0] * FT[0] + R[j, 1] * FT[1] + R[j, 2] * FT[2])
    ds[S_V + 2] -= P[Q_G]
    w = s[S_Q]
    x = s[S_Q + 1]
    y = s[S_Q + 2]
    z = s[S_Q + 3]
    p = s[S_WB]
    q = s[S_WB + 1]
    r = s[S_WB + 2]
    ds[S_Q] = 0.5 * (-x * p - y * q - z * r)
    ds[S_Q + 1] = 0.5 * (w * p + y * r - z * q)
    ds[S_Q + 2] = 0.5 * (w * q + z * p - x * r)
    ds[S_Q + 3] = 0.5 * (w * r + x * q - y * p)
    dp, dq, dr = body_acceleration(P, s, FT)
    ds[S_WB] = dp
    ds[S_WB + 1] = dq
    ds[S_WB + 2] = dr
    for j in range(N + K):
        ds[S_W + j] = u[j]


@hot
def _affine_py(P, s, R, D, FT, B, A):
    return affine(P, s, R, D, FT, B, A)[0]


@hot
def _derivative_py(s, u, P, R, D, FT, ds):
    derivative(s, u, P, R, D, FT, False, ds)


def work_d() -> np.ndarray:
    """A new D for :func:`rotor_directions` (its cos/sin memory at alpha = 0)."""
    D = np.zeros((MAX_ROTORS, D_COLS))
    D[:, D_COS] = 1.0
    return D


def _work():
    return np.zeros((3, 3)), work_d(), np.zeros(6)


def affine_terms(P: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, J) of the loop at state s: (p''', w_B'') = A + J u."""
    R, D, FT = _work()
    B = np.zeros((6, 2 * MAX_ROTORS))
    A = np.zeros(6)
    n = _affine_py(P, np.ascontiguousarray(s, dtype=float), R, D, FT, B, A)
    return A, B[:, :n].copy()


def rotor_wrench(P: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, tau), body frame, of the actuator state in s."""
    R, D, FT = _work()
    ds = np.zeros(len(s))
    _derivative_py(np.ascontiguousarray(s, dtype=float), np.zeros(len(s)), P, R, D, FT, ds)
    return FT[:3].copy(), FT[3:].copy()


def plant_derivative(P: np.ndarray, s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The plant's ds/dt at state s under inputs u (w', alpha')."""
    R, D, FT = _work()
    ds = np.zeros(len(s))
    uu = np.zeros(len(s))
    uu[:len(u)] = u
    _derivative_py(np.ascontiguousarray(s, dtype=float), uu, P, R, D, FT, ds)
    return ds
