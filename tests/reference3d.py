"""An independent reference for the 3-D rotor-geometry FL loop (issue 21, design.md §10).

Written from the issue's definition only, in numpy/scipy: no numba and nothing of tiltalloc's
3-D code, so the compiled loop can be compared against it.

- Geometry: a list of rotors (position, axis, spin, tilt_axis or None, k_f, k_m), mass and
  inertia; :func:`tiltrotor` is the built-in tilt-rotor quadrotor.
- :func:`wrench`: rotor i with w_i = omega_i^2 and u_i = Rot(tilt_axis_i, alpha_i) axis_i gives
  the force k_f w_i u_i and the torque r_i x f_i - k_m spin_i w_i u_i (body frame).
- :func:`affine`: p''' = A_p + J_p u and w_B'' = A_w + J_w u, u = (w', alpha'). A and J are the
  time derivative of (v', w_B') along the flow, taken by the *complex step*
  Im f(x + i h d) / h (exact to rounding for these analytic functions), not by a hand-derived
  formula: A along (R [w_B]x, w_B', 0, 0), J's columns along the rotor-state unit vectors.
  ``feedforward="shen"`` zeroes A's attitude rows, as Shen's simulator does (there the whole
  of A_w is the gyroscopic derivative -I^-1 (w_B' x I w_B + w_B x I w_B')).
- The references (:func:`path`): ``tiltrotor`` (circle), ``tiltrotor-ellipse``,
  ``tiltrotor-wobble``, with analytic derivatives up to p_d''' and w_d''.
- The closed loop (:func:`rhs`), the allocators ``pinv`` and ``nullspace``, and
  :func:`simulate` / :func:`run_reference` with scipy's ``solve_ivp``.

State y = (p, v, q, w_B, w, alpha): q a unit quaternion (scalar first), renormalised wherever
it is read, so its norm never matters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "G", "Rotor", "Geometry", "LoopConfig", "Path", "tiltrotor", "rotate", "wrench",
    "accelerations", "affine", "hover_w", "hover_state", "path", "PATHS", "allocate", "rhs",
    "closed_loop_jacobian", "control", "quat_to_R", "R_to_rpy", "attitude_angle", "simulate",
    "run_reference", "unpack", "null_coordinates",
]

G = 9.8
E3 = np.array([0.0, 0.0, 1.0])
_H = 1e-30  # complex step: error O(h^2 f'''), far below rounding


@dataclass(frozen=True)
class Rotor:
    """One rotor: ``position`` (m, body), thrust ``axis`` at zero tilt, ``spin`` (+-1),
    ``tilt_axis`` (None: fixed), ``k_f``, ``k_m``."""

    position: tuple
    axis: tuple
    spin: int
    tilt_axis: tuple | None
    k_f: float
    k_m: float


@dataclass(frozen=True)
class Geometry:
    """A rigid body with rotors; the array attributes are derived once."""

    mass: float
    inertia: np.ndarray
    rotors: tuple
    r: np.ndarray = field(init=False, repr=False)
    n: np.ndarray = field(init=False, repr=False)
    a: np.ndarray = field(init=False, repr=False)
    s: np.ndarray = field(init=False, repr=False)
    kf: np.ndarray = field(init=False, repr=False)
    km: np.ndarray = field(init=False, repr=False)
    tilting: np.ndarray = field(init=False, repr=False)
    inertia_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        unit = lambda v: np.asarray(v, float) / np.linalg.norm(v)  # noqa: E731
        rs = self.rotors
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("inertia", np.asarray(self.inertia, float))
        set_("r", np.array([ro.position for ro in rs], float))
        set_("n", np.array([unit(ro.axis) for ro in rs]))
        # a fixed rotor gets a zero tilt axis: Rodrigues below then returns its axis unchanged
        set_("a", np.array([unit(ro.tilt_axis) if ro.tilt_axis is not None else np.zeros(3)
                            for ro in rs]))
        set_("s", np.array([ro.spin for ro in rs], float))
        set_("kf", np.array([ro.k_f for ro in rs], float))
        set_("km", np.array([ro.k_m for ro in rs], float))
        set_("inertia_inv", np.linalg.inv(self.inertia))
        set_("tilting", np.array([i for i, ro in enumerate(rs) if ro.tilt_axis is not None],
                                 int))

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @property
    def n_tilt(self) -> int:
        return len(self.tilting)

    @property
    def n_inputs(self) -> int:
        return self.n_rotors + self.n_tilt


def tiltrotor(mass: float = 0.429, inertia=(2.237568e-3, 2.985236e-3, 4.80374e-3),
              arm: float = 0.1785, k_f: float = 8.048e-6, k_m: float = 2.423e-7) -> Geometry:
    """The tilt-rotor quadrotor: rotors at L (+x, +y, -x, -y), axis e_z, each tilting about
    its own arm, spins (-1, +1, -1, +1) (Shen & Tsuchiya's simulator parameters)."""
    arms = [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0)]
    rotors = tuple(Rotor(tuple(arm * np.array(a, float)), (0, 0, 1), s, a, k_f, k_m)
                   for a, s in zip(arms, (-1, 1, -1, 1), strict=True))
    return Geometry(mass, np.diag(inertia), rotors)


def _cross(a, b):
    """a x b over the last axis (np.cross's axis handling costs ~10x this)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rotate(a, v, angle):
    """Rot(a, angle) v by Rodrigues (unit a; a = 0 leaves v), broadcast over leading axes;
    complex-safe, so the complex step passes through it."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    adotv = np.sum(a * v, axis=-1)[..., None]
    return v * c + _cross(a, v) * s + a * adotv * (1 - c)


def _alpha_all(geom: Geometry, alpha):
    """Tilt angles per tilting rotor (..., K) -> per rotor (..., n), 0 for the fixed ones."""
    alpha = np.asarray(alpha)
    full = np.zeros(alpha.shape[:-1] + (geom.n_rotors,), dtype=alpha.dtype)
    full[..., geom.tilting] = alpha
    return full


def wrench(geom: Geometry, w, alpha):
    """(F_body, tau_body) of the rotors at w (..., n) and alpha (..., K): sum of
    f_i = k_f w_i u_i and tau_i = r_i x f_i - k_m s_i w_i u_i."""
    w = np.asarray(w)
    u = rotate(geom.a, geom.n, _alpha_all(geom, alpha))            # (..., n, 3)
    f = (geom.kf * w)[..., None] * u
    t = _cross(geom.r, f) - (geom.km * geom.s * w)[..., None] * u
    return f.sum(axis=-2), t.sum(axis=-2)


def _hat(v):
    x, y, z = v
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def accelerations(geom: Geometry, R, wB, w, alpha):
    """(v', w_B') of the rigid body: m v' = -m g e3 + R F, I w_B' = -w_B x I w_B + tau.
    Broadcast over a leading batch axis of R (..., 3, 3) and wB (..., 3)."""
    F, tau = wrench(geom, w, alpha)
    I = geom.inertia
    vdot = np.einsum("...ij,...j->...i", R, F) / geom.mass - G * E3
    wdot = (-_cross(wB, wB @ I.T) + tau) @ geom.inertia_inv.T
    return vdot, wdot


def affine(geom: Geometry, R, wB, w, alpha, feedforward: str = "full"):
    """(A (6,), J (6, n + K)) with (p''', w_B'') = A + J (w', alpha'), by the complex step.

    A is the derivative of (v', w_B') along (R' = R [w_B]x, w_B' from the dynamics, w' = 0,
    alpha' = 0); column j of J along the j-th rotor state. ``feedforward="shen"`` drops A's
    attitude rows (the gyroscopic derivative), as the simulator's ``ToBeMinused`` does."""
    return _affine(geom, R, wB, w, alpha, feedforward)[2:]


def _affine(geom: Geometry, R, wB, w, alpha, feedforward: str = "full"):
    """(v', w_B', A, J) from one batched wrench: row 0 at the state itself (real, so its real
    part is the wrench), rows 1.. with one rotor state stepped by i h."""
    if feedforward not in ("full", "shen"):
        raise ValueError(f"feedforward {feedforward!r}: accepted 'full' or 'shen'")
    R, wB, w, alpha = (np.asarray(x, float) for x in (R, wB, w, alpha))
    n, K = geom.n_rotors, geom.n_tilt
    I, Iinv, m = geom.inertia, geom.inertia_inv, geom.mass
    wc = np.repeat(w[None].astype(complex), 1 + n + K, axis=0)
    ac = np.repeat(alpha[None].astype(complex), 1 + n + K, axis=0)
    wc[1:1 + n] += 1j * _H * np.eye(n)
    ac[1 + n:] += 1j * _H * np.eye(K)
    Fc, tauc = wrench(geom, wc, ac)
    F0, tau0 = Fc[0].real, tauc[0].real
    vdot = R @ F0 / m - G * E3
    wBdot = Iinv @ (-_cross(wB, I @ wB) + tau0)
    J = np.vstack([(R @ Fc[1:].imag.T) / m, Iinv @ tauc[1:].imag.T]) / _H
    A = np.zeros(6)
    # v' = R F / m - g e3 moves only through R here (w' = alpha' = 0): along R' = R [w_B]x
    A[:3] = ((R + 1j * _H * (R @ _hat(wB))) @ F0).imag / (m * _H)
    if feedforward == "full":
        # w_B' moves through w_B only (tau is fixed with the rotor state): along w_B'
        wBc = wB + 1j * _H * wBdot
        A[3:] = (Iinv @ -_cross(wBc, I @ wBc)).imag / _H
    return vdot, wBdot, A, J


def hover_w(geom: Geometry) -> np.ndarray:
    """The actuator state w solving F w = m g e3, tau w = 0 at alpha = 0 (level): least
    squares; for the tilt-rotor w_i = m g / (4 k_f)."""
    F, tau = wrench(geom, np.eye(geom.n_rotors), np.zeros((geom.n_rotors, geom.n_tilt)))
    B = np.vstack([F.T, tau.T])                                     # column i: rotor i's wrench
    rhs_ = np.concatenate([geom.mass * G * E3, np.zeros(3)])
    w = np.linalg.lstsq(B, rhs_, rcond=None)[0]
    if np.allclose(w, w[0], rtol=1e-9, atol=0):
        # equal thrusts (the tilt-rotor): the closed form m g / sum k_f n_z, so that hover is
        # an exact fixed point rather than one to lstsq's rounding
        w = np.full_like(w, geom.mass * G / np.sum(geom.kf * geom.n[:, 2]))
    return w


def hover_state(geom: Geometry) -> np.ndarray:
    """Origin, level, at rest, alpha = 0, w at hover."""
    return np.concatenate([np.zeros(6), [1, 0, 0, 0], np.zeros(3), hover_w(geom),
                           np.zeros(geom.n_tilt)])


def unpack(geom: Geometry, y):
    """(p, v, q, w_B, w, alpha) views of a state vector."""
    n = geom.n_rotors
    return y[0:3], y[3:6], y[6:10], y[10:13], y[13:13 + n], y[13 + n:]


def quat_to_R(q) -> np.ndarray:
    """Body-to-world rotation of a (renormalised) scalar-first quaternion."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_to_rpy(R) -> np.ndarray:
    """(roll, pitch, yaw), ZYX: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1, 1)),
                     np.arctan2(R[1, 0], R[0, 0])])


def attitude_angle(Rd, R) -> float:
    """The angle of Rd^T R, by atan2 (arccos of the trace loses everything below ~1e-8)."""
    M = np.asarray(Rd).T @ R
    return float(np.arctan2(np.linalg.norm(_vee_skew(M - M.T)) / 2, (np.trace(M) - 1) / 2))


def _axis_angle(axis, phi) -> np.ndarray:
    k = _hat(np.asarray(axis, float) / np.linalg.norm(axis))
    return np.eye(3) + np.sin(phi) * k + (1 - np.cos(phi)) * (k @ k)


@dataclass(frozen=True)
class Path:
    """p_d(t) = centre + Ac cos t + As sin t, and R_d = Rot(axis, phi(t)) (``phi`` returns
    phi and its first three derivatives; None: level)."""

    centre: np.ndarray
    Ac: np.ndarray
    As: np.ndarray
    axis: np.ndarray | None = None
    phi: Callable | None = None

    def position(self, t: float) -> np.ndarray:
        """Rows p_d, p_d', p_d'', p_d''' at t."""
        c, s = np.cos(t), np.sin(t)
        # d^k/dt^k (cos t, sin t): (c, s), (-s, c), (-c, -s), (s, -c)
        cs = np.array([[c, s], [-s, c], [-c, -s], [s, -c]])
        out = cs[:, :1] * self.Ac + cs[:, 1:] * self.As
        out[0] += self.centre
        return out

    def attitude(self, t: float):
        """(R_d, w_d, w_d', w_d''): about a fixed axis, w_d = phi' axis (body = world)."""
        if self.phi is None:
            return np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3)
        ph = self.phi(t)
        return _axis_angle(self.axis, ph[0]), ph[1] * self.axis, ph[2] * self.axis, \
            ph[3] * self.axis


def _wobble_phi(t: float) -> np.ndarray:
    """phi = 0.3 sin^3 t and its first three derivatives."""
    s, c = np.sin(t), np.cos(t)
    return np.array([0.3 * s**3, 0.9 * s**2 * c, 1.8 * s * c**2 - 0.9 * s**3,
                     1.8 * c**3 - 6.3 * s**2 * c])


def _rz(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


_CIRCLE = dict(centre=np.array([-1.0, 0, 0]), Ac=np.array([1.0, 0, 0]), As=np.array([0, 1.0, 0]))
#: the issue's three built-in references
PATHS = {
    "tiltrotor": Path(**_CIRCLE),
    "tiltrotor-ellipse": Path(_rz(30) @ [-1.0, 0, 0], _rz(30) @ [1.0, 0, 0],
                              _rz(30) @ [0, 0.5, 0]),
    "tiltrotor-wobble": Path(**_CIRCLE, axis=np.ones(3) / np.sqrt(3), phi=_wobble_phi),
}


def path(name: str | Path) -> Path:
    """A reference by scenario name (or a :class:`Path`, returned as is)."""
    if isinstance(name, Path):
        return name
    if name not in PATHS:
        raise ValueError(f"unknown path {name!r}: accepted {', '.join(PATHS)}")
    return PATHS[name]


@dataclass(frozen=True)
class LoopConfig:
    """The closed loop: geometry, reference, allocator (``pinv`` | ``nullspace``), gains."""

    geom: Geometry
    path: Path
    allocator: str = "pinv"
    gains: tuple = (6.0, 12.0, 8.0)
    attitude_gains: tuple = (6.0, 12.0, 8.0)
    hold_gain: float = 1.0
    feedforward: str = "full"


def allocate(cfg: LoopConfig, J, b, w, alpha) -> np.ndarray:
    """u for J u = b: ``pinv`` J^+ b (unweighted); ``nullspace`` adds (I - J^+ J) u_p with
    u_p = -K_h (w - mean(w), alpha)."""
    Jp = np.linalg.pinv(J)
    u = Jp @ b
    if cfg.allocator == "pinv":
        return u
    if cfg.allocator == "nullspace":
        up = -cfg.hold_gain * np.concatenate([w - np.mean(w), alpha])
        return u + up - Jp @ (J @ up)
    raise ValueError(f"unknown allocator {cfg.allocator!r}: accepted 'pinv' or 'nullspace'")


def _vee_skew(M):
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def control(cfg: LoopConfig, t: float, y):
    """(u, nu, A, J, v', w_B') of the loop at (t, y)."""
    geom = cfg.geom
    p, v, q, wB, w, alpha = unpack(geom, y)
    R = quat_to_R(q)
    vdot, wBdot, A, J = _affine(geom, R, wB, w, alpha, cfg.feedforward)
    pd = cfg.path.position(t)
    Rd, wd, dwd, ddwd = cfg.path.attitude(t)
    k1, k2, k3 = cfg.gains
    c1, c2, c3 = cfg.attitude_gains
    nu_p = pd[3] + k1 * (pd[2] - vdot) + k2 * (pd[1] - v) + k3 * (pd[0] - p)
    e_R = 0.5 * _vee_skew(R.T @ Rd - Rd.T @ R)
    nu_w = ddwd + c1 * (dwd - wBdot) + c2 * (wd - wB) + c3 * e_R
    nu = np.concatenate([nu_p, nu_w])
    return allocate(cfg, J, nu - A, w, alpha), nu, A, J, vdot, wBdot


def rhs(cfg: LoopConfig, t: float, y) -> np.ndarray:
    """y' of the closed loop."""
    _, v, q, wB, _, _ = unpack(cfg.geom, y)
    u, _, _, _, vdot, wBdot = control(cfg, t, y)
    qw, qv = q[0], q[1:]
    qdot = 0.5 * np.concatenate([[-qv @ wB], qw * wB + _cross(qv, wB)])  # q (x) (0, w_B)
    return np.concatenate([v, vdot, qdot, wBdot, u])


def _exp_quat(theta):
    a = np.linalg.norm(theta)
    if a == 0:
        return np.array([1.0, 0, 0, 0])
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * theta / a])


def _qmul(a, b):
    return np.concatenate([[a[0] * b[0] - a[1:] @ b[1:]],
                           a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])])


def closed_loop_jacobian(cfg: LoopConfig, t: float, y, rel_step: float = 1e-7) -> np.ndarray:
    """d z'/d z of the closed loop by central differences, in minimal coordinates
    z = (p, v, theta, w_B, w, alpha), R = R(y) exp([theta]x). theta' = w_B + theta x w_B / 2
    is exact to first order in theta, all a Jacobian at theta = 0 needs."""
    geom = cfg.geom
    nz = len(y) - 1
    scale = np.ones(nz)
    scale[12:12 + geom.n_rotors] = max(np.max(hover_w(geom)), 1.0)   # w is ~1e5 rad^2/s^2
    q0 = y[6:10] / np.linalg.norm(y[6:10])

    def f(z):
        yy = np.concatenate([z[:6], _qmul(q0, _exp_quat(z[6:9])), z[9:]])
        d = rhs(cfg, t, yy)
        th, wB = z[6:9], z[9:12]
        return np.concatenate([d[:6], wB + 0.5 * np.cross(th, wB), d[10:]])

    z0 = np.concatenate([y[:6], np.zeros(3), y[10:]])
    Jac = np.empty((nz, nz))
    for j in range(nz):
        h = rel_step * scale[j]
        e = np.zeros(nz)
        e[j] = h
        Jac[:, j] = (f(z0 + e) - f(z0 - e)) / (2 * h)
    return Jac


def simulate(cfg: LoopConfig, t_end: float, t_eval=None, rtol: float = 1e-12,
             atol: float = 1e-13, method: str = "DOP853", y0=None) -> dict:
    """Integrate the closed loop from hover (or ``y0``) with ``solve_ivp``.

    The loop is stiff only where it starts (fastest mode ~ -4e4 s^-1 at hover, ~ -1e2 after
    10 ms): the explicit DOP853 crosses that layer on stability-limited steps under its error
    control and is then cheaper than Radau/BDF/LSODA at these tolerances (Radau agrees:
    test_integrators_agree_through_the_stiff_start). rtol 1e-12 rather than 1e-11: at 1e-11 the
    position error at 10 s is ~1e-10 m, 3e-4 of the circle's |e(10)| = 4.4e-7 m.
    ``atol`` is per unit of each state's scale (w's scale is the hover w). Returns t, p, v,
    R (N, 3, 3), rpy (N, 3), wB, w (N, n), alpha (N, K), u (N, n + K), nfev."""
    geom = cfg.geom
    y0 = hover_state(geom) if y0 is None else np.asarray(y0, float)
    scale = np.ones(len(y0))
    scale[13:13 + geom.n_rotors] = max(np.max(hover_w(geom)), 1.0)
    sol = solve_ivp(lambda t, y: rhs(cfg, t, y), (0.0, t_end), y0, method=method,
                    t_eval=t_eval, rtol=rtol, atol=atol * scale)
    if not sol.success:
        raise RuntimeError(f"solve_ivp ({method}) failed: {sol.message}")
    Y = sol.y.T
    R = np.array([quat_to_R(y[6:10]) for y in Y])
    n = geom.n_rotors
    return {
        "t": sol.t, "p": Y[:, 0:3], "v": Y[:, 3:6], "q": Y[:, 6:10], "R": R,
        "rpy": np.array([R_to_rpy(r) for r in R]), "wB": Y[:, 10:13], "w": Y[:, 13:13 + n],
        "alpha": Y[:, 13 + n:], "y": Y,
        "u": np.array([control(cfg, t, y)[0] for t, y in zip(sol.t, Y, strict=True)]),
        "nfev": sol.nfev,
    }


def run_reference(path_: str | Path, allocator: str, t_end: float, times, *,
                  geom: Geometry | None = None, rtol: float = 1e-12, atol: float = 1e-13,
                  method: str = "DOP853", **loop) -> dict:
    """The reference run keyed by issue 21's CSV column names, at ``times``.

    Columns: t, x, y, z, vx, vy, vz, roll, pitch, yaw (ZYX, rad), att_err (angle of
    R_d^T R), omega1..N (rad/s, sqrt(w_i) >= 0: the spin sits in the geometry, not the sign),
    alpha1..K, x_ref, y_ref, z_ref, err, dw1..N, dalpha1..K, and w1..N (= omega_i^2, the loop's
    own state, for comparisons without the square root). ``loop`` goes to :class:`LoopConfig`
    (gains, attitude_gains, hold_gain, feedforward)."""
    geom = tiltrotor() if geom is None else geom
    p = path(path_)
    cfg = LoopConfig(geom, p, allocator, **loop)
    times = np.asarray(times, float)
    r = simulate(cfg, t_end, t_eval=times, rtol=rtol, atol=atol, method=method)
    out = {"t": r["t"]}
    for i, k in enumerate("xyz"):
        out[k] = r["p"][:, i]
        out["v" + k] = r["v"][:, i]
    for i, k in enumerate(("roll", "pitch", "yaw")):
        out[k] = r["rpy"][:, i]
    out["att_err"] = np.array([attitude_angle(p.attitude(t)[0], R)
                               for t, R in zip(r["t"], r["R"], strict=True)])
    for i in range(geom.n_rotors):
        out[f"omega{i + 1}"] = np.sqrt(np.maximum(r["w"][:, i], 0))
    for i in range(geom.n_tilt):
        out[f"alpha{i + 1}"] = r["alpha"][:, i]
    ref = np.array([p.position(t)[0] for t in r["t"]])
    for i, k in enumerate("xyz"):
        out[k + "_ref"] = ref[:, i]
    out["err"] = np.linalg.norm(r["p"] - ref, axis=1)
    for i in range(geom.n_rotors):
        out[f"dw{i + 1}"] = r["u"][:, i]
        out[f"w{i + 1}"] = r["w"][:, i]
    for i in range(geom.n_tilt):
        out[f"dalpha{i + 1}"] = r["u"][:, geom.n_rotors + i]
    return out


def null_coordinates(out: dict) -> tuple[np.ndarray, np.ndarray]:
    """The tilt-rotor's null-space coordinates at hover from :func:`run_reference` columns:
    alternating tilt (alpha1 - alpha2 + alpha3 - alpha4)/4 and alternating thrust
    (w1 - w2 + w3 - w4)/4."""
    s = np.array([1, -1, 1, -1]) / 4
    return (np.array([out[f"alpha{i}"] for i in range(1, 5)]).T @ s,
            np.array([out[f"w{i}"] for i in range(1, 5)]).T @ s)


def _main(argv=None) -> None:
    """``python tests/reference3d.py [PATH] [ALLOCATOR] [PERIODS]``: the null-space coordinates
    once per 2 pi s period (the measurement of issue 21's drift, by this reference)."""
    import sys
    args = list(sys.argv[1:] if argv is None else argv)
    name = args[0] if args else "tiltrotor"
    alloc = args[1] if len(args) > 1 else "pinv"
    periods = int(args[2]) if len(args) > 2 else 6
    times = 2 * np.pi * np.arange(periods + 1)
    out = run_reference(name, alloc, times[-1], times)
    tilt, thrust = null_coordinates(out)
    print(f"{name} {alloc}: k, t, alternating tilt (rad), alternating thrust (rad^2/s^2), err")
    for k in range(periods + 1):
        print(f"{k:3d} {times[k]:8.3f} {tilt[k]:+.10e} {thrust[k]:+.10e} {out['err'][k]:.2e}")


if __name__ == "__main__":
    _main()
