"""The family of relative equilibria and the frame that turns with the reference.

One module for the coordinate maths every analysis shares; it reads the loop's spec
(:class:`~tiltalloc.alloc.loops.LoopSpec`: its state names and ``split_order``) and never
asks which loop it is.

The family (design section 7)
-----------------------------
With exact tracking the vehicle accelerates by the reference's ``a_r(t)``, whose direction is
``beta(t)``.  In the disc frame (mid line ``phi = (1 - r) alpha``) the force is
``(K cos(theta) (q1 + q2), K sin(theta) (q1 - q2))``; it must equal
``m |a_r| (cos delta, sin delta)`` with ``delta = beta - phi`` the split angle.  So ``delta``
alone fixes the squared speeds::

    q1 + q2 = m |a_r| cos(delta) / (K cos theta),   q1 - q2 = m |a_r| sin(delta) / (K sin theta)

and ``q >= 0`` needs ``|delta| <= theta``.  A loop whose state holds the tilt chain
``alpha .. d^(k-1) alpha`` (``split_order = k``) has a k-dimensional family
``(delta, .., d^(k-1) delta)``; its speeds' derivatives follow from holding the reference's
jerk (``q' = m J^-1 R(-phi) (j_r - phi' S a_r)``).  The loop's input ``d^k alpha`` then moves
the split at ``d^k delta = d^k beta - (1 - r) d^k alpha``: the drift flow.

The rotating frame
------------------
On the circle the orbit is a relative equilibrium: in the frame turned by ``beta(t)`` the
closed loop is autonomous.  Its error coordinates (:func:`from_world`) are::

    y = (R(-beta) e_p, R(-beta) e_v, [R(-beta) e_a, [R(-beta) e_j]], psi, [psi'])

with ``e = actual - reference`` (acceleration and jerk from the vehicle model and the plant's
state, not from the controller's ``B``) and ``psi = beta - phi`` -- the split angle on the
orbit.  ``2 * order`` error entries, then ``split_order`` split entries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltalloc.alloc import Vehicle
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.loops import LoopSpec
from tiltalloc.alloc.references import Reference
from tiltalloc.alloc.scenario import Scenario
from tiltalloc.alloc.simulator import ClosedLoop

__all__ = ["S90", "rot", "Family", "kinematics", "to_world", "from_world", "rotating_field",
           "n_coordinates", "coordinate_names", "is_relative_equilibrium",
           "require_relative_equilibria", "central_jacobian"]

S90 = np.array([[0.0, -1.0], [1.0, 0.0]])  # the 90-degree rotation: d/dphi R(phi) = S R(phi)


def central_jacobian(fun, x: np.ndarray, rel: float = 1e-6, scale: float = 1.0
                     ) -> np.ndarray:
    """The Jacobian of ``fun`` at ``x`` by central differences, step ``rel * max(1, |x_j|)
    * scale`` in each coordinate (the analyses' one finite-difference rule)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(len(x)):
        h = rel * max(1.0, abs(x[j])) * scale
        e = np.zeros(len(x))
        e[j] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.array(cols).T


def rot(b: float) -> np.ndarray:
    """Planar rotation ``R(b)``."""
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Family:
    """The split-angle family of relative equilibria of one scenario (module docstring)."""

    vehicle: Vehicle
    reference: Reference

    @classmethod
    def of(cls, scenario: Scenario) -> Family:
        return cls(scenario.vehicle, scenario.reference)

    # the constants the formulas use, read from the model objects
    mass = property(lambda self: self.vehicle.mass)
    k_f = property(lambda self: self.vehicle.k_f)
    theta = property(lambda self: self.vehicle.theta)
    r = property(lambda self: self.vehicle.r)
    omega = property(lambda self: self.reference.omega)
    period = property(lambda self: self.reference.period)

    @property
    def radius(self) -> float:
        """The circle's radius (``|a_r| / Omega^2`` at t = 0 on any other path)."""
        return getattr(self.reference, "radius", self.a_c / self.omega ** 2)

    @property
    def a_c(self) -> float:
        """``|a_r(0)|``: on the circle the centripetal acceleration R Omega^2."""
        return float(np.hypot(*self.reference.evaluate(0.0)[2]))

    @property
    def jm(self) -> np.ndarray:
        """(1/m) J_theta: disc-frame acceleration per unit q (the vehicle model, eq. 3-5)."""
        return self.vehicle.j_theta() / self.mass

    def ref(self, t: float) -> np.ndarray:
        """Rows: position, velocity, acceleration, jerk, snap of the reference at t."""
        return self.reference.evaluate(float(t))

    def beta(self, t: float) -> tuple[float, float, float]:
        """``beta, beta', beta''``: direction of the reference acceleration and its rates."""
        b, db, ddb = self.reference.acceleration_direction(float(t))
        return float(b), float(db), float(ddb)

    def accel(self, t) -> np.ndarray:
        """``|a_r(t)|``."""
        a = self.reference.evaluate(np.asarray(t, dtype=float))[2]
        return np.hypot(a[0], a[1])

    def q(self, delta, t=0.0) -> np.ndarray:
        """Squared speeds (q1, q2) on the family at ``t``, shape ``(2,) + shape(delta)``."""
        d = np.asarray(delta, dtype=float)
        s = self.mass * self.accel(t) / self.k_f
        su = s * np.cos(d) / math.cos(self.theta)
        df = s * np.sin(d) / math.sin(self.theta)
        return np.array([0.5 * (su + df), 0.5 * (su - df)])

    def dq(self, delta, t=0.0) -> np.ndarray:
        """d q / d delta at fixed t."""
        d = np.asarray(delta, dtype=float)
        s = self.mass * self.accel(t) / self.k_f
        su = -s * np.sin(d) / math.cos(self.theta)
        df = s * np.cos(d) / math.sin(self.theta)
        return np.array([0.5 * (su + df), 0.5 * (su - df)])

    def delta_of_q(self, q1, q2):
        """Split angle of the squared speeds (the simulator's ``split`` column)."""
        return self.vehicle.split_angle(np.stack(np.broadcast_arrays(q1, q2), axis=-1))

    def state(self, loop: LoopSpec, delta: float, t: float = 0.0,
              ddelta: float = 0.0) -> np.ndarray:
        """The loop's state on the family at split ``delta`` (and rate ``ddelta``) at ``t``."""
        ref = self.ref(t)
        vals = {"x": ref[0, 0], "y": ref[0, 1], "vx": ref[1, 0], "vy": ref[1, 1]}
        k = loop.split_order
        if k >= 1:
            q = self.q(delta, t)
            if np.any(q < 0):
                raise ValueError(f"split angle {delta:.4g} outside the family "
                                 "|delta| <= theta")
            b, db, _ = self.beta(t)
            w = np.sqrt(q)
            phi = b - delta
            vals.update(omega1=w[0], omega2=w[1], alpha=phi / (1.0 - self.r))
            if k >= 2:
                dphi = db - ddelta
                dq = np.linalg.solve(self.jm, rot(-phi) @ (ref[3] - dphi * S90 @ ref[2]))
                dw = dq / (2.0 * np.maximum(w, 1e-300))
                vals.update(domega1=dw[0], domega2=dw[1], dalpha=dphi / (1.0 - self.r))
        return np.array([vals[n] for n in loop.state_names], dtype=float)

    def flow(self, cl: ClosedLoop, delta: float, ddelta: float = 0.0,
             t: float = 0.0) -> tuple[float, int]:
        """``d^k delta`` the allocator commands on the family at t (k = ``split_order``), and
        the allocation status; 0 for a loop without a family."""
        loop = cl.loop
        s = self.state(loop, delta, t, ddelta)
        u, st = cl.control(t, s)
        k = loop.split_order
        if k == 0:
            return 0.0, int(st)
        dk_beta = self.beta(t)[k]
        return float(dk_beta - (1.0 - self.r) * u[loop.tilt_input]), int(st)


def is_relative_equilibrium(reference: Reference, n: int = 64, tol: float = 1e-9) -> bool:
    """Whether the path is flown at constant ``|a_r|`` and constant ``beta'`` (a circle at
    constant speed): the only paths whose orbits are relative equilibria, so that the loop is
    autonomous in the frame turned by ``beta(t)``."""
    t = np.linspace(0.0, reference.period, n, endpoint=False)
    a = reference.evaluate(t)[2]
    mag = np.hypot(a[0], a[1])
    db = np.asarray(reference.acceleration_direction(t)[1])
    return bool(np.ptp(mag) <= tol * np.max(mag) and np.ptp(db) <= tol * np.max(np.abs(db)))


def require_relative_equilibria(scenario: Scenario, what: str) -> None:
    """Raise :class:`ConfigError` (one line) when ``what`` needs the circle's equilibria."""
    if not is_relative_equilibrium(scenario.reference):
        kind = scenario.get("reference.kind")
        raise ConfigError(f"{what} does not apply to reference.kind={kind} (scenario "
                          f"{scenario.name}): it linearises about the circle's relative "
                          "equilibria, which only a circle flown at constant speed has; "
                          "accepted: reference.kind=circle (the drift analysis covers any "
                          "periodic path)")


# --- the rotating frame ---------------------------------------------------------------------

def n_coordinates(loop: LoopSpec) -> int:
    """Number of rotating-frame coordinates: ``2 order + split_order`` (= the state size)."""
    return 2 * loop.order + loop.split_order


def coordinate_names(loop: LoopSpec) -> tuple[str, ...]:
    """Names of the rotating-frame coordinates (``xi_px, xi_py, xi_vx, ..., psi, dpsi``)."""
    lv = ("p", "v", "a", "j")[:loop.order]
    return tuple(f"xi_{c}{ax}" for c in lv for ax in "xy") + tuple(
        "d" * i + "psi" for i in range(loop.split_order))


def _chains(loop: LoopSpec, x: np.ndarray, dx: np.ndarray | None):
    """Speed and tilt chains (w, w', ..) and (alpha, alpha', ..) from the state; with the
    state derivative, one level more."""
    wn, an = loop.family_names()
    ix = loop.index
    W = [np.array([x[ix[n + "1"]], x[ix[n + "2"]]]) for n in wn]
    A = [x[ix[n]] for n in an]
    if dx is not None:
        W.append(np.array([dx[ix[wn[-1] + "1"]], dx[ix[wn[-1] + "2"]]]))
        A.append(dx[ix[an[-1]]])
    return W, A


def kinematics(loop: LoopSpec, fam: Family, x: np.ndarray,
               dx: np.ndarray | None = None) -> list[np.ndarray]:
    """Acceleration and its derivatives ``[a, a', ..]`` the plant produces (vehicle model).

    From the state alone: ``split_order`` levels; with the state derivative ``dx`` one more.
    Written from the vehicle model, not from the controller's ``B``: a wrong effectiveness
    in the controller (``paper_eq27``) must show, not be assumed away.
    """
    if loop.split_order == 0:
        return []
    W, A = _chains(loop, x, dx)
    one_r = 1.0 - fam.r
    Jm = fam.jm
    w = np.maximum(W[0], 0.0)  # clipped thrust; the orbit is far from the limit anyway
    R = rot(one_r * A[0])
    out = [R @ Jm @ (w ** 2)]
    if len(W) >= 2:
        dphi = one_r * A[1]
        b = R @ Jm @ (2.0 * w * W[1])
        out.append(dphi * S90 @ out[0] + b)
        if len(W) >= 3:
            ddphi = one_r * A[2]
            ddq = 2.0 * W[1] ** 2 + 2.0 * w * W[2]
            # d/dt (phi' S a + R J q') = phi'' S a + phi' S a' + phi' S (R J q') + R J q''
            out.append(ddphi * S90 @ out[0] + dphi * S90 @ out[1] + dphi * S90 @ b
                       + R @ Jm @ ddq)
    return out


def to_world(loop: LoopSpec, fam: Family, y: np.ndarray, t: float) -> np.ndarray:
    """World state from rotating-frame error coordinates (the inverse of :func:`from_world`)."""
    b, db, _ = fam.beta(t)
    Rb = rot(b)
    ref = fam.ref(t)
    vals = {}
    vals["x"], vals["y"] = ref[0] + Rb @ y[0:2]
    vals["vx"], vals["vy"] = ref[1] + Rb @ y[2:4]
    k = loop.split_order
    if k >= 1:
        n = loop.order
        Jm = fam.jm
        a = ref[2] + Rb @ y[4:6]
        phi = b - y[2 * n]
        q = np.linalg.solve(Jm, rot(-phi) @ a)
        w = np.sqrt(np.maximum(q, 0.0))
        vals.update(omega1=w[0], omega2=w[1], alpha=phi / (1.0 - fam.r))
        if k >= 2:
            j = ref[3] + Rb @ y[6:8]
            dphi = db - y[2 * n + 1]
            dq = np.linalg.solve(Jm, rot(-phi) @ (j - dphi * S90 @ a))
            dw = dq / (2.0 * w)
            vals.update(domega1=dw[0], domega2=dw[1], dalpha=dphi / (1.0 - fam.r))
    return np.array([vals[nm] for nm in loop.state_names], dtype=float)


def from_world(loop: LoopSpec, fam: Family, x: np.ndarray, t: float) -> np.ndarray:
    """Rotating-frame error coordinates of the world state ``x`` (module docstring).

    In these coordinates the error block is exactly the designed one (rotated) at every
    point of the family, equilibrium or not, so the eigenvalues separate cleanly.
    """
    b, db, _ = fam.beta(t)
    Rt = rot(-b)
    ref = fam.ref(t)
    n, k = loop.order, loop.split_order
    ix = loop.index
    y = np.empty(n_coordinates(loop))
    y[0:2] = Rt @ (np.array([x[ix["x"]], x[ix["y"]]]) - ref[0])
    y[2:4] = Rt @ (np.array([x[ix["vx"]], x[ix["vy"]]]) - ref[1])
    if k == 0:
        return y
    lev = kinematics(loop, fam, x)
    for i, ai in enumerate(lev):
        y[4 + 2 * i:6 + 2 * i] = Rt @ (ai - ref[2 + i])
    _, A = _chains(loop, x, None)
    one_r = 1.0 - fam.r
    y[2 * n] = b - one_r * A[0]
    if k >= 2:
        y[2 * n + 1] = db - one_r * A[1]
    return y


def rotating_field(cl: ClosedLoop, fam: Family, y: np.ndarray, t: float,
                   du: np.ndarray | None = None, force: np.ndarray | None = None,
                   u: np.ndarray | None = None) -> np.ndarray:
    """``dy/dt`` of the full closed loop in rotating error coordinates (autonomous on the
    circle: any t).

    Parameters
    ----------
    du : array, optional
        Added to the allocated inputs before the plant (an actuator perturbation).
    force : array (2,), optional
        A force disturbance [N] in the rotating frame, acting on the vehicle.
    u : array, optional
        The plant's inputs instead of the allocator's (the plant alone, loop open).
    """
    loop = cl.loop
    x = to_world(loop, fam, y, t)
    if u is None:
        u = cl.control(t, x)[0]
    u = np.asarray(u, dtype=float) + (0.0 if du is None else np.asarray(du, dtype=float))
    dx = cl.derivative(t, x, u)
    b, db, ddb = fam.beta(t)
    if force is not None:
        ix = loop.index
        fa = rot(b) @ np.asarray(force, dtype=float) / fam.mass
        dx[ix["vx"]] += fa[0]
        dx[ix["vy"]] += fa[1]
    ref = fam.ref(t)
    Rt = rot(-b)
    n, k = loop.order, loop.split_order
    ix = loop.index
    d = np.empty_like(y)
    d[0:2] = y[2:4] - db * S90 @ y[0:2]
    d[2:4] = Rt @ (np.array([dx[ix["vx"]], dx[ix["vy"]]]) - ref[2]) - db * S90 @ y[2:4]
    if k == 0:
        return d
    lev = kinematics(loop, fam, x, dx)
    for i in range(1, len(lev)):
        blk = slice(2 + 2 * i, 4 + 2 * i)
        d[blk] = Rt @ (lev[i] - ref[2 + i]) - db * S90 @ y[blk]
    _, A = _chains(loop, x, dx)
    one_r = 1.0 - fam.r
    for i in range(k - 1):
        d[2 * n + i] = y[2 * n + i + 1]
    d[2 * n + k - 1] = (db, ddb)[k - 1] - one_r * A[k]
    return d
