"""The drift of the allocator's null-space coordinates, predicted from their slow flow.

A loop whose allocator leaves a null space free (``pinv``) tracks its reference exactly on a
manifold of states parametrised by the null-space coordinates ``c``: the 3-D tilt-rotor's
``alternating_tilt`` (a1 - a2 + a3 - a4)/4 [rad] and ``alternating_thrust`` (w1 - w2 + w3 -
w4)/4 [rad^2/s^2]; a planar loop's ``split`` (:mod:`.drift`).  On it ``c' = f(c, t)``, periodic
in t; the slow flow ``F(c)`` is its average over the period (derivation, and when it vanishes:
``docs/theory/null-drift.md``).

- :class:`NullSlowFlow` (3-D): the exact-tracking state at any ``c`` (the actuator state that
  gives the orbit's wrench with ``N^T a = c``), ``F(c)`` three ways: ``order=1`` the
  first-order average of ``f`` along the frozen orbit, ``order=2`` plus the oscillation's
  feedback (second-order averaging), and the default, the stroboscopic flow ``(P(c) - c) / T``
  of the period map ``P`` on the manifold (all orders; on ``tiltrotor-ellipse`` the first
  order is 17 % and the second 3 % from it, see the theory note).  Planar loops reuse
  :class:`.drift.SlowFlow` (coordinate ``split``).
- :func:`null_drift`: ``predicted_rate`` = F at the orbit the scenario's start reaches (after
  the designed transient), ``simulated_rate`` = the least-squares slope of the once-per-period
  samples, periods 4-30, of the project's own simulation from the start (:func:`simulated_rate`);
  both ``{coordinate: rate per second}``.
- :func:`slow_flow_trajectory`: ``c' = F(c)`` integrated over a long run, for the check
  against a simulation's once-per-period samples.

The angle sweep of an ellipse is :mod:`.null_drift_sweep`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from tiltalloc.alloc.errors import ConfigError, SimulationError
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop, simulate
from tiltalloc.alloc.status import Status

from .drift import CONTINUOUS_LOOP, REFERENCE_REFINE, SlowFlow
from .floquet_systems import PlanarSystem, System3D
from .frames import Family

__all__ = ["NullSlowFlow", "NullDrift", "null_drift", "simulated_rate", "predicted_rate",
           "slow_flow_trajectory", "generator", "long_run_check", "coordinates_of",
           "FIT_PERIODS", "NO_DRIFT", "RTOL"]

# the periods whose once-per-period samples the simulated slope is fitted to (4..30)
FIT_PERIODS = (4, 30)
# "no drift": |rate| x period below this fraction of the coordinate's scale (the tilt: 1 rad;
# the thrust: the mean hover w) -- the orbit's own integration is at ~1e-11 of it
NO_DRIFT = 1e-8
# the orbit's integration (DOP853), relative to the state's scale
RTOL = 1e-11


def _system(sc: Scenario):
    return System3D(sc) if sc.loop.runner else PlanarSystem(sc)


def coordinates_of(scenario: str | Scenario, allocator: str | None = None) -> list[str]:
    """The names of the null-space coordinates of a scenario's loop (``split`` planar)."""
    sc = resolve_scenario(scenario, allocator)
    if not sc.loop.runner:
        return ["split"] if sc.loop.split_order else []
    return list(_system(sc).null_names)


class NullSlowFlow:
    """The slow flow of the 3-D loop's null-space coordinates (module docstring).

    Parameters
    ----------
    system : System3D
        The loop (:mod:`.floquet_systems`).
    x0 : ndarray
        A state on the exact-tracking manifold at time ``t0`` (the run from the start after
        its transient): it gives the reference's position, attitude and wrench.
    t0 : float
        Its time; a multiple of the period (the once-per-period samples are at k T).
    samples : int
        Points per period of the averages (``order`` 1 and 2).
    """

    def __init__(self, system, x0: np.ndarray, t0: float, samples: int = 64):
        self.s = s = system
        self.T = s.period
        self.t0 = float(t0)
        self.iw = s.M.S_W
        self.x0 = np.asarray(x0, dtype=float).copy()
        self.names = list(s.null_names)
        # the scale each coordinate's "no drift" is relative to (1 rad; the hover w)
        self.scale = np.array([float(s.D[0]) if u == "rad^2/s^2" else 1.0
                               for u in s.null_units])
        self.n_avg = samples
        self._orbit = None
        self._chord: dict[float, np.ndarray] = {}

    # --- the exact-tracking manifold ---------------------------------------------------
    def _wrench(self, x: np.ndarray) -> np.ndarray:
        F, tau = self.s.M.rotor_wrench(self.s.run.P, x)
        return np.concatenate([F, tau])

    def _newton_matrix(self, x: np.ndarray) -> np.ndarray:
        """d(wrench, N^T a)/d(a / D): the wrench by central differences, in scaled units."""
        s, iw, D = self.s, self.iw, self.s.D
        Jw = np.empty((6, s.na))
        for j in range(s.na):
            h = 1e-7 * D[j]
            xp, xm = x.copy(), x.copy()
            xp[iw + j] += h
            xm[iw + j] -= h
            Jw[:, j] = (self._wrench(xp) - self._wrench(xm)) / (2.0 * h)
        return np.vstack([Jw, s.N.T]) * D

    def on_manifold(self, x: np.ndarray, c, key: float | None = None) -> np.ndarray:
        """The state x with its actuator state moved to ``N^T a = c`` at x's wrench (the
        position, velocity, attitude and body rate kept): the exact-tracking state at c.

        Newton's chord method (the matrix at x, cached under ``key``); ConfigError when it
        does not converge (c outside where the wrench can be made)."""
        s, iw, D = self.s, self.iw, self.s.D
        c = np.asarray(c, dtype=float)
        A = self._chord.get(key) if key is not None else None
        if A is None:
            A = self._newton_matrix(x)
            if key is not None:
                self._chord[key] = A
        target = self._wrench(x)
        y = x.copy()
        for _ in range(30):
            r = np.concatenate([self._wrench(y) - target, s.N.T @ y[iw:] - c])
            da = np.linalg.solve(A, -r) * D
            y[iw:] += da
            if np.max(np.abs(da) / D) < 1e-14:
                return y
        if np.max(np.abs(da) / D) < 1e-10:
            return y
        raise ConfigError(f"the null-space slow flow of {s.name}: no exact-tracking state at "
                          f"{dict(zip(self.names, c.tolist(), strict=True))} (Newton did not "
                          "converge); accepted: coordinates the rotors can reach")

    def orbit(self):
        """The frozen orbit through x0 over one period (dense solve_ivp solution)."""
        if self._orbit is None:
            s = self.s
            sol = solve_ivp(s.frozen_field, (self.t0, self.t0 + self.T), self.x0,
                            method="DOP853", rtol=RTOL, atol=RTOL * s.scale, dense_output=True)
            if sol.status != 0:
                raise SimulationError(f"the frozen orbit of {s.name}: {sol.message}")
            self._orbit = sol
        return self._orbit

    # --- the slow flow --------------------------------------------------------------------
    def rate_samples(self, c) -> tuple[np.ndarray, np.ndarray]:
        """``f(c, t)`` (rows) at ``samples`` equally spaced times of one period."""
        sol = self.orbit()
        ts = self.t0 + np.arange(self.n_avg) * (self.T / self.n_avg)
        out = np.empty((len(ts), len(self.names)))
        for i, t in enumerate(ts):
            x = self.on_manifold(sol.sol(t), c, key=float(t))
            out[i] = self.s.N.T @ self.s.field(float(t), x)[self.iw:]
        return ts, out

    def averaged(self, c, order: int = 1) -> np.ndarray:
        """The averaged rate ``<f>(c)`` (order 1) or ``<f> + <(df~/dc) w>`` (order 2, w the
        zero-mean antiderivative of the oscillation f~ = f - <f>)."""
        if order not in (1, 2):
            raise ConfigError(f"averaging order {order!r}: accepted 1 or 2")
        c = np.asarray(c, dtype=float)
        _, f = self.rate_samples(c)
        mean = f.mean(axis=0)
        if order == 1:
            return mean
        n = len(f)
        W = 2.0 * math.pi / self.T
        Fh = np.fft.rfft(f - mean, axis=0)
        k = np.arange(len(Fh))[:, None]
        G = np.zeros_like(Fh)
        G[1:] = Fh[1:] / (1j * k[1:] * W)
        G[-1] = 0.0  # the Nyquist term has no antiderivative on the grid
        w = np.fft.irfft(G, n, axis=0)
        corr = np.zeros_like(mean)
        for j in range(len(c)):
            h = 1e-6 * self.scale[j]
            e = np.zeros(len(c))
            e[j] = h
            d = (self.rate_samples(c + e)[1] - self.rate_samples(c - e)[1]) / (2.0 * h)
            corr += np.mean((d - d.mean(axis=0)) * w[:, [j]], axis=0)
        return mean + corr

    def __call__(self, c) -> np.ndarray:
        """The stroboscopic slow flow ``(P(c) - c) / T`` at ``c`` (per second): one period of
        the loop from the exact-tracking state at c, at the phase t0."""
        s = self.s
        c = np.asarray(c, dtype=float)
        x = self.on_manifold(self.x0, c, key=self.t0)
        sol = solve_ivp(s.field, (self.t0, self.t0 + self.T), x, method="DOP853", rtol=RTOL,
                        atol=RTOL * s.scale)
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            raise SimulationError(f"the slow flow of {s.name} at c = {c.tolist()}: "
                                  f"{sol.message}")
        return (s.null_coordinates(sol.y[:, -1]) - c) / self.T


def _transient(system, sc: Scenario, x_start: np.ndarray | None = None
               ) -> tuple[np.ndarray, float]:
    """The state the run from the start reaches after the designed transient (an adaptive
    DOP853 solve of the loop's field, not the project's simulator), and that time."""
    n_tr = max(system.transient_periods(), FIT_PERIODS[0] - 1)
    t1 = n_tr * system.period
    x = system.start() if x_start is None else np.asarray(x_start, dtype=float)
    sol = solve_ivp(system.field, (0.0, t1), x, method="DOP853", rtol=1e-10,
                    atol=1e-10 * system.scale)
    if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
        raise ConfigError(f"the null-space drift of {system.name}: the tracking error "
                          f"diverges from the start ({sol.message}); accepted: a loop that "
                          "tracks its reference")
    return system.wrap(sol.y[:, -1]), t1


def simulated_rate(scenario: str | Scenario, allocator: str | None = None,
                   periods: tuple[int, int] = FIT_PERIODS, overrides: dict | None = None,
                   samples: bool = False):
    """The least-squares slope [per s] of each null-space coordinate's once-per-period
    samples ``c(k T)``, k = periods[0]..periods[1], of the project's simulation
    (:func:`tiltalloc.alloc.simulator.simulate`, the scenario's own method; its output step
    set to divide the period, so the samples are rows).

    Returns ``{coordinate: rate}``; with ``samples`` also ``(k T, c(k T))`` arrays."""
    sc = resolve_scenario(scenario, allocator, overrides)
    system = _system(sc) if sc.loop.runner else None  # built once: it finds the orbit's period
    names = list(system.null_names) if system else coordinates_of(sc)
    T = system.period if system else _period(sc)
    k0, k1 = periods
    if not 0 <= k0 < k1:
        raise ConfigError(f"periods {periods!r}: accepted 0 <= first < last")
    dt0 = float(sc.get("sim.dt"))
    if sc.loop.runner:
        dt = T / max(1, round(T / dt0))
    else:  # the planar ode3 at the drift check's converged step (drift.REFERENCE_REFINE)
        dt = T / max(1, round(REFERENCE_REFINE * T / dt0))
    res = simulate(sc.with_overrides({"sim.dt": dt, "sim.every": 0}) if sc.loop.runner
                   else sc, duration=k1 * T + 0.5 * dt, **({} if sc.loop.runner else
                                                          {"dt": dt}))
    if res.status == Status.INTERRUPTED:
        raise KeyboardInterrupt
    if res.t[-1] < k1 * T - 0.5 * dt:
        raise SimulationError(f"the simulation of {sc.name} stopped at t = {res.t[-1]:.4g} s "
                              f"before period {k1} ({res.message})", res)
    if sc.loop.runner:
        ser = res.null_space_series()
        if set(names) - set(ser):
            raise ConfigError(f"the simulated drift of {sc.name}: the run's null-space series "
                              f"({', '.join(ser)}) are not the loop's coordinates "
                              f"({', '.join(names)}); accepted: the tilt-rotor layout")
    else:
        ser = {"split": np.asarray(res["split"])}
    ks = np.arange(k0, k1 + 1)
    tk = ks * T
    idx = np.searchsorted(res.t, tk - 0.5 * dt)
    out, cs = {}, {}
    for nm in names:
        ck = np.asarray(ser[nm])[idx]
        cs[nm] = ck
        out[nm] = float(np.polyfit(tk, ck, 1)[0])
    return (out, tk, cs) if samples else out


def _period(sc: Scenario) -> float:
    if sc.loop.runner:
        return _system(sc).period
    return float(sc.reference.period)


def predicted_rate(scenario: str | Scenario, allocator: str | None = None,
                   overrides: dict | None = None, x_start: np.ndarray | None = None
                   ) -> tuple[dict[str, float], dict[str, Any]]:
    """The slow flow's rate [per s] at the orbit the scenario's start reaches, and the
    details (the coordinates there, the first- and second-order averages, the flow)."""
    sc = resolve_scenario(scenario, allocator, overrides)
    if not sc.loop.runner:
        return _planar_prediction(sc)
    s = _system(sc)
    if not s.n_null:
        return {}, {"at": {}, "note": "no null space"}
    x, t0 = _transient(s, sc, x_start)
    flow = NullSlowFlow(s, x, t0)
    c0 = s.null_coordinates(x)
    F = flow(c0)
    info = {"at": dict(zip(s.null_names, c0.tolist(), strict=True)), "t": t0,
            "flow": flow, "units": list(s.null_units), "period": s.period,
            "scale": dict(zip(s.null_names, flow.scale.tolist(), strict=True))}
    return dict(zip(s.null_names, F.tolist(), strict=True)), info


def _planar_prediction(sc: Scenario) -> tuple[dict[str, float], dict[str, Any]]:
    """The split's slow flow at the averaged split the converged simulation reaches after
    the transient: FL3 the stroboscopic flow on the family (:class:`_PlanarFlow`); FL4
    (a second-order family, psi' neutral under pinv) the split's rate the transient left
    plus :class:`.drift.SlowFlow`'s acceleration at it times the time to mid-window."""
    if not sc.loop.split_order:
        return {}, {"at": {}, "note": "no split: the tilt is prescribed"}
    fam = Family.of(sc)
    cl = ClosedLoop(sc.with_overrides(CONTINUOUS_LOOP))
    sf = SlowFlow(cl, fam)
    T = float(sc.reference.period)
    t0 = (FIT_PERIODS[0] - 1) * T
    dt0 = float(sc.get("sim.dt"))
    dt = T / max(1, round(REFERENCE_REFINE * T / dt0))
    res = simulate(sc, duration=t0 + 0.5 * dt, dt=dt)
    split = np.asarray(res["split"])
    d_run = float(split[-1])
    info = {"t": t0, "units": ["rad"], "period": T, "scale": {"split": 1.0}}
    if sc.loop.split_order == 2:
        n = round(T / dt)
        d1 = (d_run - float(split[-1 - n])) / T   # the averaged rate over the last period
        acc, _ = sf(d_run, d1)
        mid = 0.5 * (FIT_PERIODS[0] + FIT_PERIODS[1]) * T
        flow = _PlanarFlow(sf, T, sc.name, cl=None, fam=fam)
        flow.rate2 = (d1, acc, t0, mid)
        return {"split": d1}, {**info, "at": {"split": d_run}, "flow": flow}
    d0 = d_run - sf.oscillation(d_run, t0)
    flow = _PlanarFlow(sf, T, sc.name, cl=cl, fam=fam, t0=t0)
    rate = flow(np.array([d_run]))[0]
    return {"split": float(rate)}, {**info, "at": {"split": d_run, "averaged": d0},
                                    "flow": flow}


class _PlanarFlow:
    """The split's stroboscopic slow flow (FL3): one period of the loop from the family's
    state at ``delta`` (exact tracking), ``(delta(t0 + T) - delta) / T``.  The averaged
    :class:`.drift.SlowFlow` (second order) is 8 % from it on the ellipse."""

    def __init__(self, sf, T: float, name: str, cl=None, fam=None, t0: float = 0.0):
        self.sf, self.T, self.name, self.cl, self.fam, self.t0 = sf, T, name, cl, fam, t0
        self.scale = np.ones(1)
        self.names = ["split"]

    def _split(self, x: np.ndarray) -> float:
        ix = self.cl.loop.index
        w1, w2 = x[ix["omega1"]], x[ix["omega2"]]
        return float(self.fam.delta_of_q(w1 * abs(w1), w2 * abs(w2)))

    def __call__(self, c) -> np.ndarray:
        d = float(np.atleast_1d(c)[0])
        if self.cl is None:  # FL4: the rate is a state; the flow moves it by the acceleration
            d1, acc, _, _ = self.rate2
            return np.array([d1])
        try:
            x = self.fam.state(self.cl.loop, d, self.t0)
        except ValueError as exc:
            raise SimulationError(f"the split's slow flow of {self.name}: {exc}") from None
        sol = solve_ivp(self.cl.field, (self.t0, self.t0 + self.T), x, method="DOP853",
                        rtol=RTOL, atol=RTOL * np.maximum(1.0, np.abs(x)))
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            raise SimulationError(f"the split's slow flow of {self.name} at {d:.4g}: "
                                  f"{sol.message}")
        return np.array([(self._split(sol.y[:, -1]) - d) / self.T])


@dataclass
class NullDrift:
    """Predicted against simulated drift of the null-space coordinates (module docstring).

    Attributes
    ----------
    coordinates : list of str
        The null-space coordinates (``alternating_tilt``, ``alternating_thrust``; ``split``).
    predicted_rate, simulated_rate : dict
        ``{coordinate: rate per second}``.
    at : dict
        The coordinates on the orbit where the prediction is taken.
    scale : dict
        The scale "no drift" is relative to (:data:`NO_DRIFT`).
    predicted_slope : dict
        The least-squares slope of the slow flow's own trajectory ``c' = F(c)`` from ``at``,
        sampled at the same periods as the simulation: where F changes along the window
        (the tilt, whose rate moves with the thrust), this is what the simulated slope is.
    averaged_rate : dict
        The first- and second-order averages at the same point (3-D), beside the flow.
    """

    scenario: str
    allocator: str
    coordinates: list[str]
    units: list[str]
    period: float
    predicted_rate: dict[str, float]
    simulated_rate: dict[str, float]
    at: dict[str, float]
    scale: dict[str, float]
    predicted_slope: dict[str, float] = field(default_factory=dict)
    averaged_rate: dict[str, dict[str, float]] = field(default_factory=dict)

    def relative_difference(self, of: str = "predicted_rate") -> dict[str, float]:
        """``|pred - sim| / max(|sim|, NO_DRIFT scale / T)`` per coordinate (``of``:
        ``predicted_rate`` or ``predicted_slope``)."""
        out = {}
        pred = getattr(self, of)
        for nm in self.coordinates:
            p, s = pred[nm], self.simulated_rate[nm]
            floor = NO_DRIFT * self.scale[nm] / self.period
            out[nm] = abs(p - s) / max(abs(s), floor)
        return out

    def drifts(self) -> dict[str, bool]:
        """Whether the predicted rate x period exceeds :data:`NO_DRIFT` of the scale."""
        return {nm: abs(self.predicted_rate[nm]) * self.period > NO_DRIFT * self.scale[nm]
                for nm in self.coordinates}

    def lines(self) -> list[str]:
        """One line per coordinate: predicted (at the start's orbit, and the slope of the
        integrated flow over the fitted periods) against simulated."""
        rel = self.relative_difference()
        rels = self.relative_difference("predicted_slope") if self.predicted_slope else {}
        dr = self.drifts()
        out = []
        for nm, u in zip(self.coordinates, self.units, strict=True):
            if not dr[nm] and abs(self.simulated_rate[nm]) * self.period <= NO_DRIFT * \
                    self.scale[nm]:
                out.append(f"{nm} no drift: predicted {self.predicted_rate[nm]:+.3g}, "
                           f"simulated {self.simulated_rate[nm]:+.3g} {u}/s (below "
                           f"{NO_DRIFT:g} x {self.scale[nm]:.6g} per period)")
                continue
            line = (f"{nm} predicted {self.predicted_rate[nm]:+.5g} {u}/s "
                    f"({100 * rel[nm]:.2g} %)")
            if nm in self.predicted_slope:
                line += (f", over periods {FIT_PERIODS[0]}-{FIT_PERIODS[1]} "
                         f"{self.predicted_slope[nm]:+.5g} ({100 * rels[nm]:.2g} %)")
            out.append(line + f"; simulated {self.simulated_rate[nm]:+.5g} {u}/s")
        return out

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "coordinates": self.coordinates, "units": self.units,
            "predicted_rate": self.predicted_rate, "simulated_rate": self.simulated_rate,
            "relative_difference": self.relative_difference(), "at": self.at,
            "scale": self.scale, "drifts": self.drifts(), "no_drift_threshold": NO_DRIFT,
            "averaged_rate": self.averaged_rate, "predicted_slope": self.predicted_slope,
            "slope_relative_difference": self.relative_difference("predicted_slope")
            if self.predicted_slope else {},
            "how": "predicted: the slow flow (P(c) - c)/T of the period map on the "
                   "exact-tracking manifold at the coordinates the run from the start "
                   "reaches after its transient (docs/theory/null-drift.md); simulated: "
                   f"least-squares slope of the once-per-period samples, periods "
                   f"{FIT_PERIODS[0]}-{FIT_PERIODS[1]}, of the scenario's own simulation"})


def null_drift(scenario: str | Scenario, allocator: str | None = None,
               overrides: dict | None = None, averages: bool = False,
               coordinates: list[str] | None = None) -> NullDrift:
    """Predicted and simulated drift rates of a scenario's null-space coordinates.

    Parameters
    ----------
    scenario : str or Scenario
        A built-in name, a TOML path or a loaded scenario (a periodic reference).
    allocator : str, optional
        Default the scenario's.
    overrides : dict, optional
        ``--set`` keys.
    averages : bool
        Also the first- and second-order averages (3-D; a few seconds more).
    coordinates : list of str, optional
        Only these null-space coordinates (default all; ConfigError for one the loop has
        not).

    Returns
    -------
    NullDrift

    Raises
    ------
    ConfigError
        An unknown scenario, allocator or key, or a loop whose tracking diverges.
    """
    sc = resolve_scenario(scenario, allocator, overrides)
    if coordinates is not None:
        have = coordinates_of(sc)
        bad = [c for c in coordinates if c not in have]
        if bad:
            raise ConfigError(f"null-space coordinate {bad[0]!r} is not one of {sc.name}'s: "
                              f"accepted {', '.join(have) or 'none (no null space)'}")
    pred, info = predicted_rate(sc)
    names = list(pred)
    sim = simulated_rate(sc) if names else {}
    slope = {}
    if names and getattr(info["flow"], "rate2", None) is not None:
        d1, acc, t0, mid = info["flow"].rate2
        slope = {"split": d1 + acc * (mid - t0)}
    elif names and not all(abs(pred[n]) * info["period"] <= NO_DRIFT * info["scale"][n]
                           for n in names):
        fl = info["flow"]
        c0 = np.array([info["at"][n] for n in names])
        tk, ck = slow_flow_trajectory(fl, c0, info["t"], FIT_PERIODS[1] * fl.T)
        sel = tk >= FIT_PERIODS[0] * fl.T - 1e-9
        slope = {n: float(np.polyfit(tk[sel], ck[sel, j], 1)[0]) for j, n in enumerate(names)}
    avg = {}
    if averages and sc.loop.runner and names:
        fl = info["flow"]
        c0 = np.array([info["at"][n] for n in names])
        avg = {f"order_{k}": dict(zip(names, fl.averaged(c0, k).tolist(), strict=True))
               for k in (1, 2)}
    T = info["period"] if "period" in info else _period(sc)  # not built again when known
    if coordinates is not None:
        keep = [i for i, n in enumerate(names) if n in coordinates]
        names = [names[i] for i in keep]
        info["units"] = [info["units"][i] for i in keep]
        pred, sim, slope = ({n: d[n] for n in names if n in d} for d in (pred, sim, slope))
    return NullDrift(sc.name, sc.allocator_name, names, list(info.get("units", [])), T,
                     pred, sim, info["at"], info.get("scale", {}), slope, avg)


def generator(flow, c) -> np.ndarray:
    """The vector field G whose time-T flow is the period map: P(c) = c + T F(c) gives
    ``G = F - (T / 2) DF F + O(T^2)`` (DF F by a difference along F).  Integrating F itself
    lags the samples by half a period of F's change (on ``tiltrotor-ellipse`` the tilt's rate
    grows 9 % a period at first: 2 % on its slope over periods 4-30)."""
    c = np.asarray(c, dtype=float)
    F = flow(c)
    eps = 1e-3 * flow.T
    DF_F = (flow(c + eps * F) - F) / eps
    return F - 0.5 * flow.T * DF_F


def slow_flow_trajectory(flow, c0, t0: float, t1: float, rtol: float = 1e-6
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The slow flow integrated from ``c0`` at ``t0`` to ``t1`` (solve_ivp RK45 on
    :func:`generator`, each step a few periods long), sampled once per period: ``(k T,
    c(k T))`` for the k T in [t0, t1]."""
    T = flow.T
    scale = np.asarray(flow.scale, dtype=float)
    tk = np.arange(math.ceil(t0 / T - 1e-9), math.floor(t1 / T + 1e-9) + 1) * T
    sol = solve_ivp(lambda t, c: generator(flow, c), (t0, tk[-1]),
                    np.atleast_1d(c0).astype(float), method="RK45", rtol=rtol,
                    atol=0.1 * NO_DRIFT * scale, t_eval=tk)
    if sol.status != 0:
        raise SimulationError(f"the slow flow's integration stopped: {sol.message}")
    return sol.t, sol.y.T


def long_run_check(scenario: str | Scenario, allocator: str | None = None,
                   t_end: float = 2000.0) -> dict[str, Any]:
    """The slow flow integrated from the orbit the start reaches (:func:`slow_flow_trajectory`)
    against the once-per-period samples of the project's simulation to ``t_end``.

    Returns ``t``, ``simulated`` and ``predicted`` ({coordinate: array}), and per coordinate
    ``worst``: the largest ``|pred - sim|`` over the total simulated drift ``|c(end) -
    c(start)|``."""
    sc = resolve_scenario(scenario, allocator)
    pred, info = predicted_rate(sc)
    names = list(pred)
    fl = info["flow"]
    T = fl.T
    k1 = int(math.floor(t_end / T + 1e-9))
    _, tk, cs = simulated_rate(sc, periods=(FIT_PERIODS[0] - 1, k1), samples=True)
    c0 = np.array([info["at"][n] for n in names])
    tp, cp = slow_flow_trajectory(fl, c0, info["t"], k1 * T)
    out: dict[str, Any] = {"t": tk, "simulated": cs, "predicted": {}, "worst": {}}
    for j, nm in enumerate(names):
        p = np.interp(tk, tp, cp[:, j])
        total = abs(float(cs[nm][-1] - cs[nm][0]))
        out["predicted"][nm] = p
        out["worst"][nm] = float(np.max(np.abs(p - cs[nm]))) / max(total, 1e-300)
        out.setdefault("total_drift", {})[nm] = total
    return out
