"""The closed loops the Floquet analysis shoots on: the planar loops and the 3-D loop.

Each system gives :func:`tiltalloc.analysis.floquet.shoot` the same few things: the field and
the frozen field (null-space coordinates held), the period, the tangent chart of the state
(3-D: the attitude as a rotation vector about the orbit's quaternion), the chart of tracking
errors and null-space coordinates the multipliers are labelled in, and the null-space
coordinates themselves.

- **Planar** (``fl3``, ``fl4``, ``gait``): the state is the loop's own; the tilt alpha grows by
  ``2 pi w / (1 - r)`` per period (``w`` the turns of the reference acceleration), which
  leaves the field unchanged.  The chart is :func:`~.frames.from_world` (errors in the frame
  turned by ``beta``, then the split psi, and for FL4 psi'), at t = 0.  Freezing: the input
  gets the multiple of B's null vector that makes ``d^k psi = 0`` (k = split order).
- **3-D** (``fl3d``): :meth:`~tiltalloc.alloc.tilt3d.simulate.Run3D.field`; the null-space
  coordinates are ``c = N^T a`` of the actuator state a (the tilt-rotor: alternating tilt and
  alternating thrust, design section 10; another geometry: the effectiveness's null space at
  hover); freezing takes from ``a'`` its component along null(J) that moves c.

The realism keys are not part of the orbit: noise and a fault make the loop non-periodic and
are left out (a note says so); sampling, delay and motor lag enter the margins
(:mod:`.floquet_margins`) as perturbations of the continuous loop's orbit.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from scipy.linalg import qr

from tiltalloc.alloc.allocators.base import make_allocator
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.alloc.simulator import integrator as I
from tiltalloc.alloc.tilt3d import integrate as IN
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d.simulate import Run3D

from .floquet_numerics import field_jacobian
from .frames import Family, from_world, rotating_field, to_world

__all__ = ["PlanarSystem", "System3D", "system_for", "common_period", "CONTINUOUS"]

# the realism keys that are set back to "off" for the orbit (and why, in the notes)
CONTINUOUS = {"controller.rate": 0.0, "controller.delay": 0, "motor.time_constant": 0.0,
              "noise.position": 0.0, "noise.velocity": 0.0, "noise.omega": 0.0,
              "noise.tilt": 0.0, "fault.time": math.inf, "controller.sampled": False}


def common_period(periods: list[float], what: str, max_den: int = 12) -> float:
    """The least common period of ``periods``, or ConfigError when two are not in a
    rational ratio p/q with q <= ``max_den`` (to 1e-9): the loop is then not periodic."""
    T = periods[0]
    for p in periods[1:]:
        fr = Fraction(p / T).limit_denominator(max_den)
        if abs(float(fr) - p / T) > 1e-9 * max(1.0, p / T):
            raise ConfigError(f"the Floquet analysis needs a periodic loop: {what} "
                              f"(periods {T:.6g} s and {p:.6g} s, ratio {p / T:.9g}, not p/q "
                              f"with q <= {max_den}); accepted: periods in a rational ratio")
        T = T * fr.numerator  # lcm of T and p = T * num / den
    return T


def _slowest_decay(*gain_sets) -> float:
    s = math.inf
    for g in gain_sets:
        r = np.roots(np.concatenate([[1.0], np.asarray(g, dtype=float)]))
        s = min(s, float(np.min(-r.real)))
    return s


class _Base:
    notes: list[str]
    n_null: int

    def transient_periods(self) -> int:
        # the designed transient (a triple pole: t^2 e^(-s t)) is below 1e-9 after 30/s
        return max(2, math.ceil(30.0 / self.decay / self.period))

    def norm(self, r: np.ndarray) -> float:
        return float(np.max(np.abs(r) / self.tscale))


class PlanarSystem(_Base):
    """A planar loop (fl3, fl4, gait) as a Floquet system (module docstring)."""

    def __init__(self, sc: Scenario):
        from .linear import check_gains  # deferred: control (python-control)

        self.notes = []
        over = {k: v for k, v in CONTINUOUS.items()}
        if sc.get("noise.position") or sc.get("noise.velocity") or sc.get("noise.omega") \
                or sc.get("noise.tilt"):
            self.notes.append("measurement noise left out (it makes the loop non-periodic)")
        if math.isfinite(sc.get("fault.time")):
            self.notes.append("the fault left out: the orbit is the loop's before it")
        if sc.get("controller.rate") or sc.get("motor.time_constant"):
            self.notes.append("the orbit is the continuous loop's; the scenario's sampling, "
                              "delay and motor lag are in the margins")
        self.original = sc
        self.sc = sc = sc.with_overrides(over)
        self.loop = loop = sc.loop
        self.decay = _slowest_decay(check_gains(sc))
        self.name = f"{sc.name} + {sc.allocator_name}"
        self.scenario_name, self.loop_name = sc.name, loop.name
        self.allocator_name = sc.allocator_name
        self.cl = ClosedLoop(sc)
        self.fam = Family.of(sc)
        self._from_world = from_world
        self._rot = rotating_field
        ref = sc.reference
        periods = [ref.period]
        if sc.get("disturbance.gust_amplitude") > 0:
            periods.append(1.0 / sc.get("disturbance.gust_frequency"))
        self.period = common_period(periods, "the reference and the gust")
        self.n = len(loop.state_names)
        self.n_null = loop.split_order
        ix = loop.index
        self.shift = np.zeros(self.n)
        self._ia = ix.get("alpha")
        if self._ia is not None:
            turns = ref.winding()[0] * round(self.period / ref.period)
            self.shift[self._ia] = 2.0 * math.pi * turns / (1.0 - self.fam.r)
        xs = self.fam.state(loop, 0.0, 0.0) if self.n_null else sc.initial_state()
        self.scale = np.maximum(1.0, np.abs(np.asarray(xs, dtype=float)))
        if self._ia is not None:
            self.scale[self._ia] = 1.0
        self.tscale = self.scale
        self.null_names = ["psi", "dpsi"][:self.n_null]
        self.null_units = ["rad", "rad/s"][:self.n_null]
        self.drift_tol = 1e-8  # rad (rad/s) per period: the orbit's integration is at 1e-11
        if self.n_null:
            self._ti = loop.tilt_input

    # --- the loop ----------------------------------------------------------------------
    # an actuator gain error u -> gain * u between the allocator and the plant (the
    # whole-input gain margin, floquet_margins.whole_input_gain_interval); None: none
    gain: np.ndarray | None = None
    # the variational Jacobian's stencil: fourth order for the multipliers (a defective
    # triple multiplier splits by the cube root of the rounding); the moved orbits of the
    # whole-input gain margin take second order, enough for a stability verdict
    var_order: int = 4

    def field(self, t: float, x: np.ndarray) -> np.ndarray:
        if self.gain is None:
            return self.cl.field(t, x)
        return self.cl.derivative(t, x, self.gain * self.cl.control(t, x)[0])

    def frozen_field(self, t: float, x: np.ndarray) -> np.ndarray:
        if not self.n_null:
            return self.field(t, x)
        u, _ = self.cl.control(t, x)
        if self.gain is not None:  # freeze what the plant gets: B's null vector is the same
            u = self.gain * u
        B = self.cl.problem(t, x, measured=True).B
        z = np.linalg.svd(B)[2][-1]          # B's null vector (3 inputs, 2 outputs)
        one_r = 1.0 - self.fam.r
        k = self.n_null
        dkb = self.fam.beta(t)[k]
        # d^k psi = d^k beta - (1 - r) u_tilt; remove the null motion that changes it
        rate = dkb - one_r * u[self._ti]
        u = u - z * (rate / (-one_r * z[self._ti]))
        return self.cl.derivative(t, x, u)

    # --- shooting ------------------------------------------------------------------------
    def start(self) -> np.ndarray:
        return np.asarray(self.sc.initial_state(), dtype=float).copy()

    def freeze_start(self, x: np.ndarray) -> np.ndarray:
        """The state with the null-space coordinates' rates set to zero (FL4: psi' = 0, the
        tracking errors kept): frozen, psi must not move."""
        if self.n_null < 2:
            return x
        y = self._from_world(self.loop, self.fam, x, 0.0)
        y[len(y) - self.n_null + 1:] = 0.0
        return to_world(self.loop, self.fam, y, 0.0)

    def wrap(self, x: np.ndarray) -> np.ndarray:
        if self._ia is None or self.shift[self._ia] == 0.0:
            return x
        x = x.copy()
        a0 = self.fam.beta(0.0)[0] / (1.0 - self.fam.r)
        x[self._ia] -= round((x[self._ia] - a0) / self.shift[self._ia]) * self.shift[self._ia]
        return x

    def fold(self, xT: np.ndarray) -> np.ndarray:
        """The state one period on, expressed where the period started (alpha less a turn)."""
        return xT - self.shift

    def residual(self, xT: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return xT - self.shift - x0

    def retract(self, x: np.ndarray, d: np.ndarray) -> np.ndarray:
        return x + d

    def variational_jacobian(self, t: float, x: np.ndarray) -> np.ndarray:
        """The true loop's Jacobian in the rotating-frame coordinates (today's linear
        analysis's chart, :func:`~.frames.rotating_field`) at the orbit's point x(t).

        Along a frozen orbit (not a trajectory of the true loop) the linearisation depends
        on the chart by a term of the order of the drift; this chart is the one in which the
        circle's orbits are relative equilibria, so there it is exactly today's Jacobian."""
        y = self._from_world(self.loop, self.fam, x, t)
        if self.gain is None:
            return field_jacobian(lambda tt, yy: self._rot(self.cl, self.fam, yy, tt), t, y,
                                  np.ones(len(y)), order=self.var_order)

        def scaled(tt, yy):
            u = self.gain * self.cl.control(tt, to_world(self.loop, self.fam, yy, tt))[0]
            return self._rot(self.cl, self.fam, yy, tt, u=u)

        return field_jacobian(scaled, t, y, np.ones(len(y)), order=self.var_order)

    def to_tangent(self, M: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The monodromy in the loop's own state from the rotating-frame one (the frame at
        t = T is the frame at t = 0: the period map conjugates by one chart)."""
        C = self.chart(x0)
        return np.linalg.solve(C, M @ C)

    def chart(self, x0: np.ndarray) -> np.ndarray:
        """d(rotating-frame errors, psi[, psi'])/dx at t = 0 (the tracking rows first)."""
        key = x0.tobytes()
        if getattr(self, "_chart_key", None) != key:
            self._chart = field_jacobian(
                lambda t, x: self._from_world(self.loop, self.fam, x, 0.0), 0.0, x0,
                self.scale)
            self._chart_key = key
        return self._chart

    def null_coordinates(self, x: np.ndarray) -> np.ndarray:
        y = self._from_world(self.loop, self.fam, x, 0.0)
        return y[len(y) - self.n_null:]


def _qmat(q: np.ndarray) -> np.ndarray:
    """L(q): q (x) p = L(q) p, quaternions (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


class System3D(_Base):
    """The 3-D loop (fl3d) as a Floquet system (module docstring)."""

    def __init__(self, sc: Scenario):
        self.notes = []
        if sc.get("controller.rate") or sc.get("motor.time_constant"):
            self.notes.append("the orbit is the continuous loop's; the scenario's sampling, "
                              "delay and motor lag are in the margins")
        self.original = sc
        # the continuous loop (its compiled field takes no realism; the realism's own run
        # need not be built, nor compiled)
        sc = sc.with_overrides({k: v for k, v in CONTINUOUS.items()
                                if k.partition(".")[2] in sc.data.get(k.partition(".")[0], {})})
        self.M = M
        self.sc = sc
        d = sc.data
        alloc = make_allocator(sc.allocator_name, loop=sc.loop.name, **sc.allocator_options())
        self.run = Run3D(sc, alloc)
        geo = self.run.geometry
        self.name = f"{sc.name} + {sc.allocator_name}"
        self.scenario_name, self.loop_name = sc.name, sc.loop.name
        self.allocator_name = sc.allocator_name
        self.decay = _slowest_decay(d["controller"]["gains"], d["controller"]["attitude_gains"])
        periods = [float(d["reference"]["period"])]
        if d["attitude"]["kind"] == "fourier":
            periods.append(float(d["attitude"]["period"]))
        self.period = common_period(periods, "the path and the attitude reference")
        self.n = len(self.run.s0)
        self.na = self.n - M.S_W
        self.nr = geo.n_rotors
        wh = max(float(np.mean(geo.hover_or_ones())), 1.0)
        self.scale = np.ones(self.n)
        self.scale[M.S_W:M.S_W + self.nr] = wh
        self.tscale = np.delete(self.scale, M.S_Q)   # tangent: 3 attitude numbers
        self.D = self.scale[M.S_W:]                  # actuator units -> scaled units
        J = M.affine_terms(self.run.P, self.run.s0)[1]
        rank = int(np.linalg.matrix_rank(J * self.D, tol=1e-9 * np.linalg.norm(J * self.D)))
        self.n_null = self.na - rank
        if self.nr == 4 and geo.n_tilts == 4 and self.n_null == 2:
            sign = np.array([1.0, -1.0, 1.0, -1.0]) / 4.0
            N = np.zeros((self.na, 2))
            N[4:, 0] = sign
            N[:4, 1] = sign
            self.null_names = ["alternating_tilt", "alternating_thrust"]
            self.null_units = ["rad", "rad^2/s^2"]
            self.drift_tol = np.array([1e-9, 1e-9 * wh])
        else:  # the null space of the scaled effectiveness at hover
            Zs = np.linalg.svd(J * self.D)[2][rank:].T
            N = Zs / self.D[:, None]  # c = Zs^T (a / D)
            self.null_names = [f"null_{i + 1}" for i in range(self.n_null)]
            self.null_units = ["scaled"] * self.n_null
            self.drift_tol = np.full(self.n_null, 1e-9)
        self.N = N
        piv = qr(J * self.D, pivoting=True)[2]
        self._piv = (np.sort(piv[:rank]), np.sort(piv[rank:]))
        self._IN = IN
        self._AW = self.run.AW.copy()
        self._AW[IN.AW_WARM] = 0.0  # as Run3D.field: no warm start between calls
        self._info = I.new_info()
        self._iw = np.zeros(self.run.n, dtype=np.int64)
        self.magnus_steps = 60
        self.linearise_on_true_run = True

    # an actuator gain error on the rates a' = u (the whole-input gain margin); None: none
    gain: np.ndarray | None = None
    var_order: int = 2
    # the moved orbits' Magnus steps (floquet_margins.whole_input_gains)
    whole_steps: int = 30

    def field(self, t: float, x: np.ndarray) -> np.ndarray:
        """:meth:`Run3D.field` without its per-call allocations (the Jacobians call it
        tens of thousands of times)."""
        run, w, IN = self.run, self.run.work, self._IN
        ds = np.zeros(self.n)
        IN._stage(run.method, run.need_pref, float(t), np.ascontiguousarray(x, float), run.P,
                  run.RP, run.AT, self._AW, run.wu, run.wv, self._info, False, *w[:5],
                  *w[5:12], self._iw, *w[13:21], ds)
        if self.gain is not None:  # u -> gain * u between the allocator and the plant
            ds[self.M.S_W:] *= self.gain
        return ds

    def frozen_field(self, t: float, x: np.ndarray) -> np.ndarray:
        ds = self.field(t, x)
        if not self.n_null:
            return ds
        M = self.M
        J = M.affine_terms(self.run.P, x)[1] * self.D
        # a basis of null(J) from the pivot columns picked at hover (any basis serves:
        # Z (N^T Z)^-1 N^T does not depend on it), cheaper than an SVD per call
        p, q = self._piv
        Zs = np.zeros((self.na, self.n_null))
        Zs[p] = -np.linalg.solve(J[:, p], J[:, q])
        Zs[q] = np.eye(self.n_null)
        Z = Zs * self.D[:, None]
        u = ds[M.S_W:]
        ds[M.S_W:] = u - Z @ np.linalg.solve(self.N.T @ Z, self.N.T @ u)
        return ds

    @property
    def input_names(self) -> list[str]:
        """The allocator's inputs: w' of each rotor, then alpha' of each tilt."""
        return ([f"dw{i + 1}" for i in range(self.nr)]
                + [f"dalpha{i + 1}" for i in range(self.na - self.nr)])

    def start(self) -> np.ndarray:
        return self.run.s0.copy()

    def fold(self, xT: np.ndarray) -> np.ndarray:
        return xT

    def freeze_start(self, x: np.ndarray) -> np.ndarray:
        return x

    def wrap(self, x: np.ndarray) -> np.ndarray:
        x = x.copy()
        q = x[self.M.S_Q:self.M.S_Q + 4]
        x[self.M.S_Q:self.M.S_Q + 4] = q / np.linalg.norm(q)
        return x

    def _split(self, x):
        i = self.M.S_Q
        return x[i:i + 4], np.delete(x, range(i, i + 4))

    def residual(self, xT: np.ndarray, x0: np.ndarray) -> np.ndarray:
        i = self.M.S_Q
        q0, qT = x0[i:i + 4], xT[i:i + 4] / np.linalg.norm(xT[i:i + 4])
        dq = _qmat(q0).T @ qT                     # q0^* (x) qT
        rho = 2.0 * np.sign(dq[0] or 1.0) * dq[1:]
        lin = np.delete(xT - x0, range(i, i + 4))
        return np.concatenate([lin[:i], rho, lin[i:]])

    def retract(self, x: np.ndarray, d: np.ndarray) -> np.ndarray:
        i = self.M.S_Q
        out = x.copy()
        lin = np.delete(x, range(i, i + 4)) + np.delete(d, range(i, i + 3))
        rho = d[i:i + 3]
        ang = np.linalg.norm(rho)
        e = np.concatenate([[math.cos(ang / 2)], (np.sinc(ang / (2 * math.pi)) / 2) * rho])
        q = _qmat(x[i:i + 4]) @ e
        out[:i] = lin[:i]
        out[i:i + 4] = q / np.linalg.norm(q)
        out[i + 4:] = lin[i:]
        return out

    def _tangent_maps(self, x0):
        i = self.M.S_Q
        n = self.n
        E = np.zeros((n, n - 1))
        P = np.zeros((n - 1, n))
        lin = [j for j in range(n) if not i <= j < i + 4]
        for k, j in enumerate(lin):
            tk = k if k < i else k + 3
            E[j, tk] = 1.0
            P[tk, j] = 1.0
        L = _qmat(x0[i:i + 4])
        E[i:i + 4, i:i + 3] = 0.5 * L[:, 1:]
        P[i:i + 3, i:i + 4] = 2.0 * L.T[1:, :]
        return E, P

    def to_tangent(self, M: np.ndarray, x0: np.ndarray) -> np.ndarray:
        E, P = self._tangent_maps(x0)
        return P @ M @ E

    def chart(self, x0: np.ndarray) -> np.ndarray:
        """Rows: p, v, attitude (rotation vector), w_B, then p'' and w_B' (from the field),
        then the null-space coordinates N^T a, in the tangent chart at x0."""
        M = self.M
        nt = self.n - 1
        iv, iw = M.S_V, M.S_WB

        def acc(t, xi):
            x = self.retract(x0, xi)
            ds = self.field(0.0, x)
            return np.concatenate([ds[iv:iv + 3], ds[iw:iw + 3]])

        C = np.zeros((nt, nt))
        C[:12, :12] = np.eye(12)
        C[12:18] = field_jacobian(acc, 0.0, np.zeros(nt), self.tscale)
        C[18:, 12:] = self.N.T
        # rows in comparable units: the chart's scaling does not move the multipliers
        return C / np.maximum(np.max(np.abs(C), axis=1, keepdims=True), 1e-300)

    def null_coordinates(self, x: np.ndarray) -> np.ndarray:
        return self.N.T @ x[self.M.S_W:]


def system_for(scenario, allocator: str | None = None):
    """The Floquet system of a scenario (planar or 3-D) with its allocator."""
    sc = resolve_scenario(scenario, allocator)
    if sc.loop.runner:
        return System3D(sc)
    return PlanarSystem(sc)
