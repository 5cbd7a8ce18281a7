"""The paper's FL3 in 3-D (loop ``fl3d``): the allocation problem, the recorder, the limits.

Outputs position (3) and body angular acceleration (3); inputs the rates of the signed
squared propeller speeds and the tilt rates (Shen & Tsuchiya's simulator, in any rotor
geometry).  With (p''', w_B'') = A + J u (:mod:`.model`)::

    nu_p = p_d''' + k1 (p_d'' - p'') + k2 (p_d' - p') + k3 (p_d - p)
    nu_w = w_d'' + c1 (w_d' - w_B') + c2 (w_d - w_B) + c3 e_R,  e_R = vee(R^T R_d - R_d^T R) / 2

and the allocator gets B = J, nu - A.  Bounds (the planar loops' rate bound, in w = omega^2):
``-gamma (w - omega_min^2) <= w' <= gamma (omega_max^2 - w)``; ``|alpha| <= tilt_max`` the same
way, and ``|alpha'| <= tilt_rate``.  Preference: ``u_p = -K_h (w - mean w, alpha)``.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from ..loops.base import LoopSpec, register_loop
from . import model as M
from . import paths as PA
from .geometry import geometry_from_section

__all__ = ["FL3D_SPEC", "pack", "build", "bounds", "record", "n_columns", "columns"]

CODE = 3
FL3D_SPEC = register_loop(LoopSpec(
    module=__name__, name="fl3d", code=CODE, order=3,
    state_names=("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r"),
    input_names=(), extra_columns=(), initial_keys=("position", "velocity"),
    reference_order=3, tilt_scheduled=False, split_order=0,
    description="FL3 in 3-D on a rotor geometry (tilt-rotor quadrotor: 8 inputs)",
    keys="tiltalloc.alloc.tilt3d.keys", runner="tiltalloc.alloc.tilt3d.simulate"))


def pack(scenario) -> np.ndarray:
    """The kernels' parameter vector of a 3-D scenario (:func:`.model.pack`)."""
    d = scenario.data
    return M.pack(geometry_from_section(d["vehicle"]), d["controller"], d["limits"])


def columns(n_rot: int, n_tilt: int) -> tuple[str, ...]:
    """The CSV columns of a run (issue 21; design section 10)."""
    return (("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "att_err")
            + tuple(f"omega{i + 1}" for i in range(n_rot))
            + tuple(f"alpha{i + 1}" for i in range(n_tilt))
            + ("x_ref", "y_ref", "z_ref", "err")
            + tuple(f"dw{i + 1}" for i in range(n_rot))
            + tuple(f"dalpha{i + 1}" for i in range(n_tilt)) + ("status",))


def n_columns(n_rot: int, n_tilt: int) -> int:
    return 16 + 2 * (n_rot + n_tilt)


@inlined
def _axis_rotation(AT, phi, Rd):
    """R_d = Rot(a, phi) (Rodrigues) into Rd."""
    ax = AT[1]
    ay = AT[2]
    az = AT[3]
    c = math.cos(phi)
    s = math.sin(phi)
    v = 1.0 - c
    Rd[0, 0] = c + ax * ax * v
    Rd[0, 1] = ax * ay * v - az * s
    Rd[0, 2] = ax * az * v + ay * s
    Rd[1, 0] = ay * ax * v + az * s
    Rd[1, 1] = c + ay * ay * v
    Rd[1, 2] = ay * az * v - ax * s
    Rd[2, 0] = az * ax * v - ay * s
    Rd[2, 1] = az * ay * v + ax * s
    Rd[2, 2] = c + az * az * v


@inlined
def attitude_error(R, Rd):
    """e_R = vee(R^T R_d - R_d^T R) / 2."""
    m01 = R[0, 0] * Rd[0, 1] + R[1, 0] * Rd[1, 1] + R[2, 0] * Rd[2, 1]
    m10 = R[0, 1] * Rd[0, 0] + R[1, 1] * Rd[1, 0] + R[2, 1] * Rd[2, 0]
    m02 = R[0, 0] * Rd[0, 2] + R[1, 0] * Rd[1, 2] + R[2, 0] * Rd[2, 2]
    m20 = R[0, 2] * Rd[0, 0] + R[1, 2] * Rd[1, 0] + R[2, 2] * Rd[2, 0]
    m12 = R[0, 1] * Rd[0, 2] + R[1, 1] * Rd[1, 2] + R[2, 1] * Rd[2, 2]
    m21 = R[0, 2] * Rd[0, 1] + R[1, 2] * Rd[1, 1] + R[2, 2] * Rd[2, 1]
    return 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)


@inlined
def attitude_angle(R, Rd):
    """The angle of R_d^T R (rad), from its trace and its skew part."""
    ex, ey, ez = attitude_error(R, Rd)
    tr = 0.0
    for i in range(3):
        for k in range(3):
            tr += R[k, i] * Rd[k, i]
    return math.atan2(math.sqrt(ex * ex + ey * ey + ez * ez), 0.5 * (tr - 1.0))


@inlined
def build(t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, need_pref, need_bounds=True):
    """Fill the allocation problem at (t, s); return the number of inputs n.  Without
    ``need_bounds`` lo and hi are left alone (the pinv family's fast path ignores them: its
    caller fills them with :func:`bounds` only when it falls back to the general solver)."""
    n, dp, dq, dr = M.affine(P, s, R, D, FT, B, nu)  # nu holds A for now
    PA.path_at(RP, t, ref)
    f0, f1, f2, f3 = PA.phi_at(AT, t)
    if AT[0] != 0.0:  # else R_d = I (written once, by the workspace)
        _axis_rotation(AT, f0, Rd)
    ex, ey, ez = attitude_error(R, Rd)
    im = 1.0 / P[M.Q_MASS]
    k1 = P[M.Q_K]
    k2 = P[M.Q_K + 1]
    k3 = P[M.Q_K + 2]
    for j in range(3):
        acc = im * (R[j, 0] * FT[0] + R[j, 1] * FT[1] + R[j, 2] * FT[2])
        if j == 2:
            acc -= P[M.Q_G]
        nu[j] = (ref[3, j] + k1 * (ref[2, j] - acc) + k2 * (ref[1, j] - s[M.S_V + j])
                 + k3 * (ref[0, j] - s[M.S_P + j]) - nu[j])
    c1 = P[M.Q_C]
    c2 = P[M.Q_C + 1]
    c3 = P[M.Q_C + 2]
    e = (ex, ey, ez)
    dw = (dp, dq, dr)
    for j in range(3):
        a = AT[1 + j]
        nu[3 + j] = (f3 * a + c1 * (f2 * a - dw[j]) + c2 * (f1 * a - s[M.S_WB + j])
                     + c3 * e[j] - nu[3 + j])
    if need_bounds:
        bounds(s, P, n, lo, hi)
    if need_pref:
        N = int(P[M.Q_NROT])
        mean = 0.0
        for i in range(N):
            mean += s[M.S_W + i]
        mean /= N
        h = P[M.Q_HOLD]
        for i in range(N):
            up[i] = -h * (s[M.S_W + i] - mean)
        for j in range(N, n):
            up[j] = -h * s[M.S_W + j]
    return n


@inlined
def bounds(s, P, n, lo, hi):
    """The allocation bounds lo, hi at state s (the module docstring's rate bounds)."""
    N = int(P[M.Q_NROT])
    g = P[M.Q_GAMMA]
    wmin = P[M.Q_WMIN]
    wmax = P[M.Q_WMAX]
    for i in range(N):
        w = s[M.S_W + i]
        lo[i] = -g * (w - wmin)
        hi[i] = g * (wmax - w) if wmax < np.inf else np.inf
    tmax = P[M.Q_TMAX]
    trate = P[M.Q_TRATE]
    for j in range(N, n):
        a = s[M.S_W + j]
        lo[j] = -trate
        hi[j] = trate
        if tmax < np.inf:
            lo[j] = max(lo[j], -g * (a + tmax))
            hi[j] = min(hi[j], g * (tmax - a))


@inlined
def signed_root(w):
    return math.sqrt(w) if w >= 0.0 else -math.sqrt(-w)


@hot
def record(t, s, u, status, P, RP, AT, ref, R, Rd, row):
    """One output row (:func:`columns`)."""
    N = int(P[M.Q_NROT])
    K = int(P[M.Q_NTILT])
    M.rotation_of(s, R)
    PA.path_at(RP, t, ref)
    f0, f1, f2, f3 = PA.phi_at(AT, t)
    _axis_rotation(AT, f0, Rd)
    angle = attitude_angle(R, Rd)
    row[0] = t
    for j in range(6):
        row[1 + j] = s[j]
    row[7] = math.atan2(R[2, 1], R[2, 2])                    # roll (ZYX)
    row[8] = -math.asin(max(-1.0, min(1.0, R[2, 0])))        # pitch
    row[9] = math.atan2(R[1, 0], R[0, 0])                    # yaw
    row[10] = angle
    for i in range(N):
        row[11 + i] = signed_root(s[M.S_W + i])
    for j in range(K):
        row[11 + N + j] = s[M.S_W + N + j]
    b = 11 + N + K
    e2 = 0.0
    for j in range(3):
        row[b + j] = ref[0, j]
        d = ref[0, j] - s[j]
        e2 += d * d
    row[b + 3] = math.sqrt(e2)
    for j in range(N + K):
        row[b + 4 + j] = u[j]
    row[b + 4 + N + K] = status


@inlined
def at_limit(s, u, P, lo, hi, n):
    """An input on its bound, or a speed or tilt past its limit."""
    N = int(P[M.Q_NROT])
    for i in range(N):
        w = s[M.S_W + i]
        if w < P[M.Q_WMIN] or w > P[M.Q_WMAX]:
            return True
    for j in range(N, n):
        if abs(s[M.S_W + j]) > P[M.Q_TMAX]:
            return True
    return False


@inlined
def project(s):
    """Back onto the unit quaternions after a step (a rotation stays a rotation)."""
    k = 1.0 / math.sqrt(s[M.S_Q] ** 2 + s[M.S_Q + 1] ** 2 + s[M.S_Q + 2] ** 2
                        + s[M.S_Q + 3] ** 2)
    for j in range(4):
        s[M.S_Q + j] *= k
