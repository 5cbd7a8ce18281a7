"""State drift: the flow an allocator induces on the family of relative equilibria.

With exact tracking the states that follow a periodic reference form a family over the split
angle ``delta`` (design card section 7); each allocator moves the state along it at a rate
``delta' = f(delta[, t])``.  :class:`SlowFlow` evaluates that flow on the real loop (period
averaged off the circle), :func:`drift_rate` and :func:`weight_sweep` tabulate it, and
:func:`drift_analysis` integrates it and checks the prediction against a simulation.  The
derivation (the family, pinv's null-space rate, FL4's second-order family, averaging on any
periodic path) is in ``docs/theory/drift.md``; a plant that differs from the model is
:mod:`tiltalloc.analysis.mismatch_drift`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import chebyshev as C
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tiltalloc.alloc.allocators import available_allocators
from tiltalloc.alloc.errors import ConfigError, SimulationError
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.plotting import finish_layout
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop, simulate
from tiltalloc.alloc.status import Status

from .frames import Family, is_relative_equilibrium
from .mismatch_drift import MismatchFamily, MismatchFlow, plant_mismatch

__all__ = ["Family", "DriftAnalysis", "drift_analysis", "drift_rate", "weight_sweep",
           "SlowFlow", "N_AVERAGE", "REFERENCE_REFINE", "limit_check"]

# points per period of the average of f(delta, t) (trapezoid: exact for harmonics below this)
N_AVERAGE = 48
# the simulation the prediction is compared with: ode3 at the scenario's sim.dt / this.  The
# scenario's own step (0.01 s) is 0.1-0.3 % from a converged solution on the ellipse over
# 2000 s; ode3 is third order, so a tenth of the step leaves ~1e-3 of that
REFERENCE_REFINE = 10


class SlowFlow:
    """The split's flow on the family, averaged over the reference's period.

    ``f(delta, [delta',] t)`` is what the allocator commands (:meth:`Family.flow`); on a
    periodic path it is periodic in t and the slow flow is its period average (first-order
    averaging); the oscillation about the average is :meth:`oscillation`.  On the circle f
    does not depend on t (rotation invariance) and the average is f itself.
    """

    def __init__(self, cl: ClosedLoop, fam: Family, n: int | None = None):
        self.cl, self.fam = cl, fam
        self.order = cl.loop.split_order
        if n is None:  # one sample is the exact average where f does not depend on t
            n = 1 if is_relative_equilibrium(fam.reference) else N_AVERAGE
        self.t = np.arange(n) * (fam.period / n)

    def samples(self, delta: float, ddelta: float = 0.0) -> tuple[np.ndarray, int]:
        vals = np.empty(len(self.t))
        worst = 0
        for i, t in enumerate(self.t):
            vals[i], st = self.fam.flow(self.cl, delta, ddelta, float(t))
            worst = max(worst, st)
        return vals, worst

    def tabulate(self, degree: int = 48) -> None:
        """Replace the first-order slow flow by its Chebyshev interpolant on the family
        (``degree + 1`` nodes): each value costs 3 x ``N_AVERAGE`` allocations, and the
        integration, the rate curve and the end state need thousands."""
        if self.order != 1 or len(self.t) == 1:
            return
        edge = self.fam.theta * (1.0 - 1e-6)
        x = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        vals, sts = zip(*(self._slow(float(edge * xi)) for xi in x), strict=True)
        self._cheb = C.Chebyshev.fit(edge * x, np.array(vals), degree, domain=[-edge, edge])
        self._cheb_status = int(max(sts))

    def __call__(self, delta: float, ddelta: float = 0.0) -> tuple[float, int]:
        """Slow ``d^k delta`` and the worst allocation status over the period."""
        cheb = getattr(self, "_cheb", None)
        if cheb is not None and abs(delta) <= self.fam.theta:
            return float(cheb(delta)), self._cheb_status
        return self._slow(delta, ddelta)

    def _slow(self, delta: float, ddelta: float = 0.0) -> tuple[float, int]:
        """Slow ``d^k delta`` and the worst allocation status over the period.

        First order (one tilt state): second-order averaging,
        ``<f> + <(d f~/d delta) w>`` with ``f~ = f - <f>`` and ``w`` its zero-mean
        antiderivative -- the oscillation of the split about its average feeds back through
        the slope of f, and on the ellipse that term is as large as ``<f>`` itself.  Second
        order (FL4): the plain average.  Where f does not depend on t both are f.
        """
        vals, st = self.samples(delta, ddelta)
        mean = float(np.mean(vals))
        if len(vals) == 1 or self.order != 1:
            return mean, st
        h = 1e-6
        fp, _ = self.samples(delta + h, ddelta)
        fm, _ = self.samples(delta - h, ddelta)
        slope = (fp - fm) / (2 * h)
        w = self._antiderivative(vals - mean)
        return mean + float(np.mean((slope - np.mean(slope)) * w)), st

    def _antiderivative(self, ftilde: np.ndarray) -> np.ndarray:
        """Zero-mean periodic antiderivative of zero-mean samples (spectral)."""
        n = len(ftilde)
        F = np.fft.rfft(ftilde)
        k = np.arange(len(F))
        W = 2.0 * math.pi / self.fam.period
        G = np.zeros_like(F)
        G[1:] = F[1:] / (1j * k[1:] * W)
        if n % 2 == 0:
            G[-1] = 0.0  # the Nyquist term has no antiderivative on the grid
        return np.fft.irfft(G, n)

    def oscillation(self, delta: float, t: float, ddelta: float = 0.0) -> float:
        """The zero-mean periodic part ``w(delta, t)`` of the split about its average."""
        vals, _ = self.samples(delta, ddelta)
        if len(vals) == 1:
            return 0.0
        n = len(vals)
        F = np.fft.rfft(vals - np.mean(vals))
        W = 2.0 * math.pi / self.fam.period
        out = 0.0
        for kk in range(1, (n + 1) // 2):
            c = F[kk] / n / (1j * kk * W)
            out += 2.0 * float(np.real(c * np.exp(1j * kk * W * t)))
        return out


def _flow(sf: SlowFlow, delta: float, ddelta: float = 0.0) -> tuple[float, int]:
    """Period-averaged delta' (first order) or delta'' (second order), and its status."""
    return sf(delta, ddelta)


def drift_rate(scenario: str | Scenario, allocator: str | None = None, delta=0.0,
               overrides: list[str] | dict | None = None) -> np.ndarray:
    """Drift rate ``delta' = f(delta)`` [rad/s] the allocator induces on the family.

    For a second-order family (FL4) this is ``delta''`` at ``delta' = 0`` (rad/s^2); for a
    loop without a family (the gait plan) it is zero.  On a periodic path other than the
    circle it is the period average.  Points where the allocation is singular (a propeller at
    rest) give NaN.
    """
    sc = resolve_scenario(scenario, allocator, overrides)
    sf = SlowFlow(ClosedLoop(sc), Family.of(sc))
    d = np.atleast_1d(np.asarray(delta, dtype=float))
    out = np.empty_like(d)
    for i, di in enumerate(d):
        try:
            v, st = _flow(sf, float(di))
        except ValueError:
            v, st = math.nan, 0
        out[i] = v if st < Status.SINGULAR else math.nan
    return out if np.ndim(delta) else out[0]


def weight_sweep(scenario: str | Scenario = "fl3", tilt_weights=(0.1, 0.3, 1.0, 3.0, 10.0),
                 delta: float = 0.0) -> dict[str, list[float]]:
    """Drift rate of ``wpinv`` at ``delta`` as a function of its weight on alpha'.

    Theory (docs/theory/drift.md): ``f = Omega w3^2 n3^2 / (n1^2 + n2^2 + w3^2 n3^2)``, so a
    cheap tilt (small w3) lets the minimum-norm solution turn the disc instead of moving the
    split, and the drift vanishes as ``w3 -> 0``.
    """
    rates = [float(drift_rate(scenario, "wpinv", delta,
                              overrides={"allocator.weights": [1.0, 1.0, float(w)]}))
             for w in tilt_weights]
    return {"tilt_weight": [float(w) for w in tilt_weights], "rate": rates}


def _end_state(sf: SlowFlow, fam: Family, delta0: float) -> dict[str, Any]:
    """Where the first-order drift from delta0 stops: a zero of f, or one thrust alone."""
    th = fam.theta
    f0, _ = _flow(sf, delta0)
    if f0 == 0.0:
        return _end_dict(sf, fam, delta0, "equilibrium")
    sgn = 1.0 if f0 > 0 else -1.0
    end = sgn * th
    grid = np.linspace(delta0, end, 400)[1:]
    prev_d, prev_f = delta0, f0
    for d in grid:
        if abs(abs(d) - th) < 1e-9:
            break
        f, st = _flow(sf, float(d))
        if st >= Status.SINGULAR:
            break
        if np.sign(f) != np.sign(prev_f):
            root = brentq(lambda x: _flow(sf, x)[0], prev_d, float(d), xtol=1e-12)
            return _end_dict(sf, fam, root, "equilibrium")
        prev_d, prev_f = float(d), f
    return _end_dict(sf, fam, end, "one thrust alone")


def _end_dict(sf: SlowFlow, fam: Family, delta: float, kind: str) -> dict[str, Any]:
    q = fam.q(delta)
    st = Status.OK
    if abs(abs(delta) - fam.theta) > 1e-9:
        st = Status(_flow(sf, delta)[1])
        if kind == "equilibrium" and st == Status.AT_BOUND:  # the drift ends on a bound
            kind = "at a bound"
    else:
        q = np.where(np.abs(q) < 1e-9 * np.max(np.abs(q)), 0.0, q)
    return {"delta": float(delta), "q1": float(q[0]), "q2": float(q[1]), "kind": kind,
            "allocation_status": st.name.lower()}


@dataclass
class DriftAnalysis:
    """Predicted versus simulated state drift of one scenario and allocator.

    Attributes
    ----------
    times : list of float
        Comparison times [s].
    predicted, simulated : dict
        ``delta``, ``q1``, ``q2`` at ``times`` from the reduced flow and from the full
        simulation.
    rel_error : dict
        ``|pred - sim| / sim`` for ``q1`` and ``q2`` at ``times``; ``sim`` is the converged
        reference: the compiled ode3 loop at the scenario's ``sim.dt`` /
        :data:`REFERENCE_REFINE` (``reference``).
    run_error : dict
        The scenario's own run (at its ``sim.dt``) against that reference, ``|run - sim| /
        sim``: how far the fixed-step run the user gets is from it.
    reference : dict
        What ``simulated`` is: ``dt``, the scenario's ``run_dt``, ``method``.
    rate_curve : dict
        The drift rate ``f(delta)`` on a grid over the family (FL3; FL4 at ``delta' = 0``).
    rate_at_start : float
        ``f(delta(t_start))`` (FL3) or ``delta'(t_start)`` (FL4).
    end_state : dict
        Where the drift stops (``delta``, ``q1``, ``q2``, ``kind``).
    weights : dict
        ``wpinv``'s drift rate at the start angle versus its weight on alpha' (FL3).
    """

    scenario: str
    loop: str
    allocator: str
    t_start: float
    t_end: float
    order: int
    times: list[float]
    predicted: dict[str, list[float | None]]
    simulated: dict[str, list[float | None]]
    rel_error: dict[str, list[float | None]]
    rate_at_start: float
    rate_curve: dict[str, list[float | None]]
    end_state: dict[str, Any]
    weights: dict[str, list[float]] | None
    sim_status: str
    prediction_valid_until: float
    drifts: bool
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    reference_kind: str = "circle"
    period: float = math.nan
    mismatch_flow: str | None = None
    run_error: dict[str, list[float | None]] = field(default_factory=dict)
    reference: dict[str, Any] = field(default_factory=dict)
    #: the prediction against the scenario's own omega limits (:func:`limit_check`)
    limits: dict[str, Any] = field(default_factory=dict)

    @property
    def max_rel_error(self) -> float:
        """Largest relative error in q1, q2 over the comparison times."""
        vals = [v for k in ("q1", "q2") for v in self.rel_error[k] if v is not None]
        return max(vals) if vals else math.nan

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "t_start": self.t_start, "t_end": self.t_end, "order": self.order,
            "times": self.times, "predicted": self.predicted, "simulated": self.simulated,
            "rel_error": self.rel_error, "max_rel_error": self.max_rel_error,
            "run_error": self.run_error, "reference": self.reference,
            "rate_at_start": self.rate_at_start, "rate_curve": self.rate_curve,
            "end_state": self.end_state, "weights": self.weights,
            "sim_status": self.sim_status,
            "prediction_valid_until": self.prediction_valid_until, "drifts": self.drifts,
            "reference_kind": self.reference_kind, "period": self.period,
            "limits": self.limits,
            "slow_flow": ("the period average of f(delta, t) over the reference's period"
                          if self.reference_kind != "circle" else "f(delta), exact (the "
                          "circle's flow does not depend on t)") + (
                              "" if self.mismatch_flow is None else
                              f"; plant mismatch: {self.mismatch_flow} flow"),
        })

    def plot(self, fig=None):
        """omega^2 predicted vs simulated, and the drift rate over the family."""
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

        if fig is None:
            fig = plt.figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        s = self.series
        if "t_sim" in s:
            ax1.plot(s["t_sim"], s["q1_sim"], "C0", lw=2, alpha=0.5, label=r"$\omega_1^2$ sim")
            ax1.plot(s["t_sim"], s["q2_sim"], "C1", lw=2, alpha=0.5, label=r"$\omega_2^2$ sim")
        if "t_pred" in s:
            ax1.plot(s["t_pred"], s["q1_pred"], "C0--", label=r"$\omega_1^2$ predicted")
            ax1.plot(s["t_pred"], s["q2_pred"], "C1--", label=r"$\omega_2^2$ predicted")
        if "t_sim" in s:  # scale to the drift, not to the transient's peak
            late = s["t_sim"] >= self.t_start
            if np.any(late):
                top = max(np.max(s["q1_sim"][late]), np.max(s["q2_sim"][late]))
                ax1.set_ylim(0.0, 1.1 * top)
        ax1.axvline(self.t_start, color="0.5", ls=":", lw=0.8)
        ax1.set_xlabel("t [s]")
        ax1.set_ylabel(r"$\omega^2$ [rad$^2$/s$^2$]")
        ax1.set_title(f"{self.scenario} + {self.allocator}: simulated from 0 s, predicted from "
                      f"t = {self.t_start:g} s (dotted)")
        ax1.legend(fontsize=8)
        d = np.array([np.nan if v is None else v for v in self.rate_curve["delta"]])
        f = np.array([np.nan if v is None else v for v in self.rate_curve["rate"]])
        ax2.plot(d, f)
        ax2.axhline(0.0, color="k", lw=0.5)
        ax2.set_xlabel(r"split angle $\delta$ [rad]")
        ax2.set_ylabel(r"$\dot\delta$ [rad/s]" if self.order == 1
                       else r"$\ddot\delta$ at $\dot\delta = 0$ [rad/s$^2$]")
        ax2.set_title("drift rate over the family")
        finish_layout(fig)
        return fig


CONTINUOUS_LOOP = {"motor.time_constant": 0.0, "controller.rate": 0.0, "controller.delay": 0,
                   "controller.sampled": False}


def drift_analysis(scenario: str | Scenario, allocator: str | None = None,
                   t_start: float = 100.0, t_end: float = 2000.0) -> DriftAnalysis:
    """Predict the state drift from the slow flow and check it against a simulation.

    On any periodic path (``reference.kind = circle`` or ``fourier``): the slow flow is the
    period average of ``f(delta, t)`` (:class:`SlowFlow`), integrated from the simulated
    split at ``t_start``; the predicted ``q`` at a time t is the family's at the averaged
    split plus its periodic oscillation, under the reference's ``|a_r(t)|`` there.  On the
    circle both reduce to the exact flow ``delta' = f(delta)``.

    Parameters
    ----------
    scenario : str or Scenario
        ``"fl3"``, ``"gait"``, ``"fl4"``, ``"ellipse"`` or a loaded scenario.
    allocator : str, optional
        Registered allocator name; default the scenario's.
    t_start : float
        When to leave the simulation for the slow flow (after the transient).
    t_end : float
        Last time of the prediction and of the simulation.

    Returns
    -------
    DriftAnalysis
    """
    if not 0.0 < t_start < t_end:
        raise ConfigError(f"drift analysis needs 0 < t_start < t_end, got {t_start}, {t_end}")
    sc = resolve_scenario(scenario, allocator)
    loop = sc.loop
    # the flow of the loop with ideal motors and a continuous controller: the family's
    # state has no motor states (a lagged loop's control read the lag's layout as the
    # loop's: a drift of 2 rad/s predicted where nullspace holds, and a stiff integration)
    cl, fam = ClosedLoop(sc.with_overrides(CONTINUOUS_LOOP)), Family.of(sc)
    sf = SlowFlow(cl, fam)
    flow_kind = None
    if plant_mismatch(sc) and loop.split_order == 2:
        flow_kind = "matched (the second-order slow flow under mismatch is not derived)"
    elif plant_mismatch(sc) and not is_relative_equilibrium(fam.reference):
        flow_kind = "matched (the slow flow under mismatch is derived on the circle only)"
    elif plant_mismatch(sc) and not math.isclose(sc.vehicle.r, sc.plant.r, rel_tol=1e-12):
        flow_kind = "matched (a different inertia ratio leaves no relative equilibrium)"
    if (plant_mismatch(sc) and loop.split_order == 1 and is_relative_equilibrium(fam.reference)
            and math.isclose(sc.vehicle.r, sc.plant.r, rel_tol=1e-12)):
        # the plant differs from the model: the split moves on the mismatched loop's slow
        # manifold, not on the model's family (docs/theory/mismatch-drift.md)
        try:
            sf = MismatchFlow(sc)
            fam = MismatchFamily(fam, sf)
            flow_kind = ("mismatch (first-order manifold F_xi = 0: the split mode is not "
                         "slow; exact at the equilibria)" if sf.first_order else "mismatch")
        except (SimulationError, ValueError, np.linalg.LinAlgError):
            sf = SlowFlow(cl, fam)
            flow_kind = "matched (the mismatched slow manifold was not found)"
    sf.tabulate()
    run_dt = sc.get("sim.dt")
    every = max(1, int(round(1.0 / run_dt)))  # one row per second is plenty for a slow drift
    run = simulate(sc, duration=t_end, every=every)
    if run.status == Status.INTERRUPTED:  # the command's interrupt, not a short simulation
        raise KeyboardInterrupt
    # the prediction is compared with a converged run (module constant REFERENCE_REFINE),
    # not with the fixed-step run at the scenario's own step
    dt = run_dt / REFERENCE_REFINE
    res = simulate(sc, duration=t_end, dt=dt, every=every * REFERENCE_REFINE)
    if res.status == Status.INTERRUPTED:
        raise KeyboardInterrupt
    t_sim = res.t
    q1s, q2s = res.q1, res.q2
    d_sim = res["split"]
    reference = {"method": "ode3 (the compiled loop)", "dt": dt, "run_dt": run_dt,
                 "refine": REFERENCE_REFINE}
    times = [t for t in (t_start, 200.0, 500.0, 1000.0, 1500.0, t_end)
             if t_start <= t <= t_end]
    times = sorted(set(times))

    i0 = int(np.searchsorted(t_sim, t_start - 1e-9))
    if i0 >= len(t_sim):
        raise SimulationError(f"no drift to predict: the simulation stopped before t_start "
                              f"= {t_start:g} s ({res.message})", res)
    t0 = float(t_sim[i0])
    d0 = float(d_sim[i0])
    order = loop.split_order
    th = fam.theta
    edge = th * (1.0 - 1e-6)

    sol = None
    osc0 = 0.0
    if order == 0:
        t_pred = np.array([t0, t_end])
        d_pred = np.zeros(2)
        valid_until = t_end
        rate0 = 0.0
    else:
        if order == 1:
            # the averaged split starts where the simulated one is, less its oscillation
            osc0 = sf.oscillation(d0, t0)
            y0 = [d0 - osc0]

            def rhs(t, y):
                return [_flow(sf, float(np.clip(y[0], -edge, edge)))[0]]
        else:
            _, tilt = loop.family_names()
            dd0 = float(fam.beta(t0)[1] - (1.0 - fam.r) * res[tilt[1]][i0])
            y0 = [d0, dd0]

            def rhs(t, y):
                return [y[1], _flow(sf, float(np.clip(y[0], -edge, edge)), y[1])[0]]

        def hit_edge(t, y):
            return abs(y[0]) - edge

        hit_edge.terminal = True
        sol = _integrate_slow_flow(rhs, (t0, t_end), y0, hit_edge)
        valid_until = float(sol.t[-1])
        t_pred = np.linspace(t0, valid_until, 400)
        d_pred = sol.sol(t_pred)[0]
        rate0 = float(rhs(t0, y0)[0])

    def pred_at(t):
        if t > valid_until + 1e-9:
            return None
        if order == 0:
            return float(np.interp(t, t_pred, d_pred))
        d = float(sol.sol(t)[0])
        if order == 1 and osc0 != 0.0:
            d += sf.oscillation(d, t)
        return d

    pred = {"delta": [], "q1": [], "q2": []}
    simd = {"delta": [], "q1": [], "q2": []}
    rel = {"q1": [], "q2": []}
    run_err: dict[str, list[float | None]] = {"q1": [], "q2": []}
    for t in times:
        j = int(np.argmin(np.abs(t_sim - t)))
        have_sim = abs(t_sim[j] - t) <= 0.5 * every * dt + 1e-9
        dp = pred_at(float(t_sim[j]) if have_sim else t)
        qp = fam.q(dp, float(t_sim[j])) if dp is not None else None
        pred["delta"].append(dp)
        pred["q1"].append(None if qp is None else float(qp[0]))
        pred["q2"].append(None if qp is None else float(qp[1]))
        simd["delta"].append(float(d_sim[j]) if have_sim else None)
        simd["q1"].append(float(q1s[j]) if have_sim else None)
        simd["q2"].append(float(q2s[j]) if have_sim else None)
        jr = int(np.argmin(np.abs(run.t - t_sim[j]))) if len(run.t) else 0
        have_run = have_sim and len(run.t) and abs(run.t[jr] - t_sim[j]) < 1e-6
        for k, qi, qs in (("q1", 0, q1s), ("q2", 1, q2s)):
            if qp is None or not have_sim or qs[j] == 0:
                rel[k].append(None)
            else:
                rel[k].append(float(abs(qp[qi] - qs[j]) / abs(qs[j])))
            rq = run.q1 if k == "q1" else run.q2
            run_err[k].append(float(abs(rq[jr] - qs[j]) / abs(qs[j]))
                              if have_run and qs[j] != 0 else None)

    grid = np.linspace(-th, th, 61)[1:-1]
    if order == 0:
        rates = np.zeros_like(grid)
    else:
        rates = np.array([_safe_flow(sf, float(d)) for d in grid])
    equilibria = _equilibria(sf, grid, rates) if order == 1 else []
    end = _end_state(sf, fam, d0) if order == 1 else _end_state_2(fam, sol, valid_until,
                                                                   t_end, d_pred, order)
    if end.get("kind") == "one thrust alone":
        end["after"] = _after_one_thrust(sc.get("plant.saturation"))
    weights = None
    if order == 1 and "wpinv" in _names():
        weights = weight_sweep(sc, delta=d0)
    drifts = bool(order > 0 and abs(d_pred[-1] - d_pred[0]) > 1e-3)

    qs_pred = fam.q(d_pred, t_pred)
    series = {"t_sim": t_sim, "q1_sim": q1s, "q2_sim": q2s, "delta_sim": d_sim,
              "t_pred": t_pred, "q1_pred": qs_pred[0], "q2_pred": qs_pred[1],
              "delta_pred": d_pred}
    return DriftAnalysis(sc.name, loop.name, sc.allocator_name, float(t_start), float(t_end),
                         order, [float(t) for t in times], pred, simd, rel, rate0,
                         {"delta": grid.tolist(), "rate": rates.tolist(),
                          "equilibria": equilibria}, end, weights,
                         res.status.name.lower(), valid_until, drifts, series,
                         sc.get("reference.kind"), float(fam.period), flow_kind,
                         run_err, reference, limit_check(sc, end, t_pred, qs_pred))


def limit_check(sc, end: dict[str, Any], t_pred: np.ndarray, q_pred: np.ndarray
                ) -> dict[str, Any]:
    """Where the predicted drift runs outside the scenario's own limits
    ``limits.omega_min <= omega <= limits.omega_max``: the end state, and the first time
    on the predicted path.  The reduced flow itself knows no limits (it is the family of
    exact tracking), so such a prediction is one the loop cannot follow: it meets a limit
    there instead.

    Returns
    -------
    dict
        ``omega_min``, ``omega_max``; ``end_outside`` (the sentence, or None),
        ``first_outside_time`` (s, or None) and ``first_outside`` (the sentence, or None).
    """
    lo, hi = float(sc.get("limits.omega_min")), float(sc.get("limits.omega_max"))

    def outside(q1: float, q2: float) -> str | None:
        for i, q in ((1, q1), (2, q2)):
            w = math.sqrt(max(float(q), 0.0))
            if w > hi * (1.0 + 1e-9):
                return f"omega{i} = {w:.4g} rad/s > limits.omega_max = {hi:g}"
            if w < lo * (1.0 - 1e-9):
                return f"omega{i} = {w:.4g} rad/s < limits.omega_min = {lo:g}"
        return None

    end_txt = outside(end["q1"], end["q2"])
    first_t, first_txt = None, None
    q_pred = np.asarray(q_pred, dtype=float)
    if q_pred.ndim == 2 and q_pred.shape[-1] == len(t_pred):
        for j in range(len(t_pred)):
            txt = outside(q_pred[0, j], q_pred[1, j])
            if txt is not None:
                first_t, first_txt = float(t_pred[j]), txt
                break
    return {"omega_min": lo, "omega_max": hi, "end_outside": end_txt,
            "first_outside_time": first_t, "first_outside": first_txt}


#: right-hand sides DOP853 may take on the slow flow before it is judged stiff and Radau
#: takes over (measured: the ellipse with motor.time_constant = 0.05 took 75 649 steps, 1.13 M
#: evaluations, and had not reached t_end after 197 s of CPU; the built-in scenarios need
#: far fewer)
STIFF_EVALUATIONS = 100_000


class _Stiff(Exception):
    pass


def _integrate_slow_flow(rhs, span, y0, event):
    """The slow flow from ``y0`` over ``span``: DOP853, or Radau (implicit) when the flow is
    stiff -- a steep f near its equilibrium holds an explicit method to tiny steps."""
    count = [0]

    def counted(t, y):
        count[0] += 1
        if count[0] > STIFF_EVALUATIONS:
            raise _Stiff
        return rhs(t, y)

    try:
        return solve_ivp(counted, span, y0, method="DOP853", rtol=1e-10, atol=1e-12,
                         events=event, dense_output=True)
    except _Stiff:
        return solve_ivp(rhs, span, y0, method="Radau", rtol=1e-10, atol=1e-12,
                         events=event, dense_output=True)


def _equilibria(sf: SlowFlow, grid: np.ndarray, rates: np.ndarray
                ) -> list[dict[str, float | bool]]:
    """Zeros of the first-order flow inside the family, with their slope (stability)."""
    out = []
    for i in range(len(grid) - 1):
        a, b = rates[i], rates[i + 1]
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        if a == 0.0 or a * b < 0:
            d = float(grid[i]) if a == 0.0 else brentq(
                lambda x: _flow(sf, x)[0], float(grid[i]), float(grid[i + 1]), xtol=1e-13)
            h = 1e-6
            slope = (_flow(sf, d + h)[0] - _flow(sf, d - h)[0]) / (2 * h)
            out.append({"delta": d, "slope": float(slope), "stable": bool(slope < 0)})
    return out


def _safe_flow(sf: SlowFlow, d: float) -> float:
    try:
        v, st = _flow(sf, d)
    except ValueError:
        return math.nan
    return v if st < Status.SINGULAR else math.nan


def _end_state_2(fam: Family, sol, valid_until: float, t_end: float, d_pred: np.ndarray,
                 order: int) -> dict[str, Any]:
    """End of the drift for the gait loop (none) and FL4 (where the integration stops)."""
    if order == 0:
        q = fam.q(0.0)
        return {"delta": 0.0, "q1": float(q[0]), "q2": float(q[1]), "kind": "no family",
                "allocation_status": "ok"}
    d = float(d_pred[-1])
    if valid_until < t_end - 1e-9:
        q = fam.q(math.copysign(fam.theta, d))
        q = np.where(np.abs(q) < 1e-6 * np.max(np.abs(q)), 0.0, q)
        return {"delta": math.copysign(fam.theta, d), "q1": float(q[0]), "q2": float(q[1]),
                "kind": "one thrust alone", "time": valid_until, "allocation_status": "ok"}
    q = fam.q(d)
    rate = float(sol.sol(t_end)[1])
    return {"delta": d, "q1": float(q[0]), "q2": float(q[1]),
            "kind": "drifting at t_end" if abs(rate) > 1e-6 else "equilibrium",
            "rate": rate, "allocation_status": "ok"}


_AFTER = {
    "clip": ("plant.saturation = clip: the controller keeps integrating the stopped "
             "propeller's omega below zero while the plant's thrust uses max(omega, 0) -- a "
             "controller-plant mismatch; a divergence after this point (FL4 + pinv) is caused "
             "by that mismatch, not by the drift alone"),
    "clamp": ("plant.saturation = clamp: the propeller stops at zero and the controller sees "
              "it: no mismatch, the loop can keep tracking on one thrust"),
    "none": ("plant.saturation = none: omega may go negative with thrust K omega^2 >= 0 and "
             "the controller's model stays the plant's: no mismatch"),
}


def _after_one_thrust(model: str) -> dict[str, str]:
    """What happens once the drift has stopped a propeller, by the plant's saturation model
    (the cause the findings name for a divergence that follows)."""
    return {"plant_saturation": model, "mismatch": model == "clip",
            "cause": _AFTER.get(model, model)}


def _names() -> list[str]:
    return available_allocators()
