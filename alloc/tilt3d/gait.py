"""The 3-D gait (issue 22, item 2): the null-space coordinates of the actuator state prescribed.

At hover the 6 x n effectiveness J leaves k = n - 6 directions of the actuator state free;
``pinv`` leaves them neutral (they drift), ``nullspace`` pulls them back by a preference.  The
gait *prescribes* them instead, as the planar gait plan prescribes the tilt: k linear
coordinates ``c = C x`` of the actuator state x = (w, alpha) follow a schedule ``c_d(t)``, by
k extra rows of the allocation problem::

    [ J ] u = [ nu - A                    ]      d = c_d'(t) + K_g (c_d(t) - C x)
    [ C ]     [ d                         ]

(``K_g`` = ``gait.gain``).  With exact rows, ``(C x)' = d``, so ``e = c_d - C x`` obeys
``e' = -K_g e`` from ``e(0) = 0``: the coordinates are the schedule, to the integrator's order.

The coordinates (:func:`gait_rows`): on a vehicle with 4 rotors that all tilt (the tilt-rotor)
the design's alternating tilt ``(a1 - a2 + a3 - a4)/4`` and alternating thrust
``(w1 - w2 + w3 - w4)/4``; on any other geometry an orthonormal basis V of the null space of
``J D`` at hover (D = diag(hover w, 1): the scaled inputs the allocators weigh), ``C = V^T D^-1``.

Schedule (keys ``gait.*``, :mod:`.keys`): each coordinate is held at its start value, or
follows ``c_d(t) = c(0) + sum_h a_h (cos(h W t) - 1) + b_h sin(h W t)``, W = 2 pi / period
(it starts where the state starts: no jump).

The solve (:func:`solve`), as the planar gait honours its bounds (``qp`` with the gait rows
pinned): the pinned system is square (n x n).  Its exact solution, by the weighted
minimum-norm kernel (a pivoted QR that proves full rank at ``allocator.rank_tol``, else a
Jacobi SVD), is taken when it lies inside the box.  Rank below n: status ``singular`` (the run
stops there, with the time and the state).  Outside the box: the bounded least squares of the
tracking rows, ``min ||W_v (J u - nu)||^2 + eps ||W_u (u - u_p)||^2`` over the box with
``C u = d`` exact, by the method of multipliers around the compiled active-set ``qp`` (the
planar API's matrix pins, :func:`tiltalloc.alloc.allocators.api._solve_matrix_pins`, in
compiled form): ``status`` ``at_bound`` when it met the pins, ``fallback`` when it could not
(pins the box cannot meet).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import hot
from ..allocators import general as G
from ..allocators import kernel as AK
from ..errors import ConfigError
from . import model as M
from .geometry import Geometry

__all__ = ["gait_rows", "pack_gait", "schedule", "coordinates", "solve", "MAX_NULL",
           "NAMED", "G_HEAD"]

#: the null-space dimensions a geometry can have (the allocators take 16 inputs, J has 6 rows)
MAX_NULL = G.MAX_N - 6
#: the tilt-rotor's named coordinates, in row order
NAMED = ("alternating_tilt", "alternating_thrust")

# the gait block, appended to the loop's parameter vector at M.N_P
G_K, G_GAIN, G_OMEGA, G_H = 0, 1, 2, 3
G_HEAD = 4
_ALM_ITER = 30
_ALM_TOL = 1e-12
_ALM_STEP = 1e4   # sqrt(rho) over the largest weighted row of J: a step cuts |C u - d| ~1e-8


def named(geo: Geometry) -> bool:
    """Whether the geometry's coordinates are the named alternating tilt and thrust."""
    return geo.n_rotors == 4 and geo.n_tilts == 4


def gait_rows(geo: Geometry) -> tuple[np.ndarray, tuple[str, ...]]:
    """(C, names): the k x n rows of the gait's coordinates ``c = C (w, alpha)``."""
    n = geo.n_inputs
    if named(geo):
        s = np.array([1.0, -1.0, 1.0, -1.0]) / 4.0
        C = np.zeros((2, n))
        C[0, 4:] = s
        C[1, :4] = s
        return C, NAMED
    w = geo.hover()
    D = np.concatenate([np.maximum(np.abs(w), 1.0), np.ones(geo.n_tilts)])
    W = geo.wrench_map(w, np.zeros(geo.n_tilts)) * D
    _, sv, Vt = np.linalg.svd(W)
    rank = int(np.sum(sv > 1e-10 * sv[0]))
    V = Vt[rank:]
    return V / D, tuple(f"null{i + 1}" for i in range(V.shape[0]))


def coefficients(section: dict[str, Any], names: tuple[str, ...]) -> np.ndarray:
    """(k, 2, H) cos and sin coefficients of each coordinate's schedule (zeros: held)."""
    lists = [(section[f"{nm}_cos"], section[f"{nm}_sin"]) for nm in names]
    H = max(max(len(a), len(b)) for a, b in lists) if lists else 1
    out = np.zeros((len(names), 2, H))
    for i, (a, b) in enumerate(lists):
        out[i, 0, :len(a)] = a
        out[i, 1, :len(b)] = b
    return out


def pack_gait(geo: Geometry, section: dict[str, Any], s0: np.ndarray) -> np.ndarray:
    """The gait block the compiled solve reads after the loop's vector (layout ``G_*``, then
    the row scales (k), the start values c(0) (k), C (k x n) and the coefficients (k, 2, H))."""
    C, names = gait_rows(geo)
    k, n = C.shape
    coef = coefficients(section, names)
    H = coef.shape[2]
    x0 = s0[M.S_W:M.S_W + n]
    # each pinned row scaled to unit norm in the weighted inputs (w' by the hover w), so that
    # the rank test of the square system sees rows of one size
    D = np.concatenate([np.maximum(np.abs(geo.hover_or_ones()), 1.0), np.ones(geo.n_tilts)])
    rs = 1.0 / np.maximum(np.linalg.norm(C * D, axis=1), 1e-300)
    head = np.array([k, section["gain"], 2.0 * math.pi / section["period"], H], dtype=float)
    return np.concatenate([head, rs, C @ x0, C.ravel(), coef.ravel()])


def schedule(block: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """c_d(t) (k, len(t)) of a gait block (Python; what the compiled solve prescribes)."""
    k, W, H = int(block[G_K]), block[G_OMEGA], int(block[G_H])
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if k == 0:
        return np.zeros((0, t.size))
    o = G_HEAD + k
    c0 = block[o:o + k]
    n = (len(block) - G_HEAD - 2 * k - 2 * k * H) // k
    coef = block[G_HEAD + 2 * k + k * n:].reshape(k, 2, H)
    h = np.arange(1, H + 1)[:, None] * W * t[None, :]
    return c0[:, None] + coef[:, 0] @ (np.cos(h) - 1.0) + coef[:, 1] @ np.sin(h)


def coordinates(geo: Geometry, w: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """C (w, alpha) along the last axis: (rows, k)."""
    C, _ = gait_rows(geo)
    return np.concatenate([w, alpha], axis=-1) @ C.T


def check_section(geo: Geometry, section: dict[str, Any]) -> None:
    """Schedules given for coordinates this geometry does not have are refused."""
    C, names = gait_rows(geo)
    given = [key[:-4] for key, v in section.items()
             if key.endswith(("_cos", "_sin")) and any(x != 0.0 for x in v)]
    wrong = sorted({g for g in given if g not in names})
    if wrong:
        have = ", ".join(f"gait.{nm}_cos/_sin" for nm in names) or "none (no null space)"
        raise ConfigError(f"gait.{wrong[0]}_cos/_sin do not apply to this geometry "
                          f"({geo.n_rotors} rotors, {geo.n_tilts} tilting, {C.shape[0]} "
                          f"null-space coordinates): it accepts {have}")


@hot
def solve(t, s, P, B, nu, lo, hi, wu, wv, AW, up, use_pref, u0, wset, GA, GT, GI, GV, GP, u):
    """The gait's u at (t, s): B[:6], nu[:6], lo, hi, up from the loop's build; returns the
    status.  Uses B's rows 6 .. 6 + k and nu[6 .. 6 + 3k] (the pinned rows, their right side
    and the multipliers)."""
    N = int(P[M.Q_NROT])
    n = N + int(P[M.Q_NTILT])
    b0 = M.N_P
    k = int(P[b0 + G_K])
    gain = P[b0 + G_GAIN]
    W = P[b0 + G_OMEGA]
    H = int(P[b0 + G_H])
    o_rs = b0 + G_HEAD
    o_c0 = o_rs + k
    o_C = o_c0 + k
    o_cf = o_C + k * n
    m = 6 + k
    for r in range(k):
        c = 0.0
        for j in range(n):
            c += P[o_C + r * n + j] * s[M.S_W + j]
        cd = P[o_c0 + r]
        dcd = 0.0
        for h in range(H):
            a = P[o_cf + (2 * r) * H + h]
            b = P[o_cf + (2 * r + 1) * H + h]
            hw = (h + 1) * W
            ch = math.cos(hw * t)
            sh = math.sin(hw * t)
            cd += a * (ch - 1.0) + b * sh
            dcd += hw * (b * ch - a * sh)
        sc = P[o_rs + r]
        for j in range(n):
            B[6 + r, j] = sc * P[o_C + r * n + j]
        nu[6 + r] = sc * (dcd + gain * (cd - c))
        nu[m + r] = nu[6 + r]    # d, kept for the multipliers' steps
        nu[m + k + r] = 0.0      # the multipliers
    eps = AW[0]
    rank_tol = AW[2]
    max_iter = int(AW[3])
    st = G.solve_single(AK.WPINV, m, n, B, nu, lo, hi, wu, wv, eps, up, False, u0, False,
                        wset, rank_tol, max_iter, GA, GT, GI, GV, GP, u)
    if st != AK.OK:
        return st  # singular (the pinned system lost rank) or non-finite: the run stops
    inside = True
    for j in range(n):
        tol = 1e-12 * (abs(lo[j]) + abs(hi[j]) + abs(u[j])) if math.isfinite(lo[j] + hi[j]) \
            else 1e-12 * abs(u[j])
        if u[j] < lo[j] - tol or u[j] > hi[j] + tol:
            inside = False
    if inside:
        return AK.OK
    # bounded: the method of multipliers around the active-set qp, C u = d kept exact
    big = 0.0
    for i in range(6):
        r2 = 0.0
        for j in range(n):
            r2 += (wv[i] * B[i, j] / wu[j]) ** 2
        big = max(big, math.sqrt(r2))
    sr = _ALM_STEP * max(big, 1.0)
    rho = sr * sr
    for r in range(k):
        for j in range(n):
            B[6 + r, j] *= sr
    for j in range(n):
        wset[j] = 0
        u0[j] = min(max(u[j], lo[j]), hi[j])
    warm = True
    st = AK.FALLBACK
    for _ in range(_ALM_ITER):
        for r in range(k):
            nu[6 + r] = sr * (nu[m + r] - nu[m + k + r] / (2.0 * rho))
        q = G.solve_single(AK.QP, m, n, B, nu, lo, hi, wu, wv, eps, up, use_pref, u0, warm,
                           wset, rank_tol, max_iter, GA, GT, GI, GV, GP, u)
        if q >= AK.FALLBACK:
            break
        met = True
        for r in range(k):
            cu = 0.0
            mag = 0.0
            for j in range(n):
                cu += B[6 + r, j] * u[j]
                mag += abs(B[6 + r, j] * u[j])
            viol = cu / sr - nu[m + r]
            nu[m + k + r] += 2.0 * rho * viol
            if abs(viol) > _ALM_TOL * (1.0 + abs(nu[m + r]) + mag / sr):
                met = False
        for j in range(n):
            u0[j] = u[j]
        if met:
            st = AK.OK
            for j in range(n):
                if wset[j] != 0:
                    st = AK.AT_BOUND
            break
    return st
