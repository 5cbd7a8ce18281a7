"""State drift theory: the flow an allocator induces on the family of relative equilibria.

The family (design section 7)
-----------------------------
With exact tracking on the circle the vehicle accelerates by the centripetal ``a_c = V^2/R``
toward the centre, whose direction is ``beta = Omega t``.  In the disc frame (mid line
``phi = (1 - r) alpha``) the force is ``(K cos(theta) (q1 + q2), K sin(theta) (q1 - q2))``;
it must equal ``m a_c (cos delta, sin delta)`` with ``delta = beta - phi`` the angle from the
mid line to the centre direction.  So ``delta`` alone fixes the squared speeds::

    q1 + q2 = m a_c cos(delta) / (K cos theta),   q1 - q2 = m a_c sin(delta) / (K sin theta)

and ``q >= 0`` needs ``|delta| <= theta`` (``delta = +-theta``: one thrust alone).  ``delta``
is the ``split`` column of a simulation (the angle of the net thrust from the mid line),
because with exact tracking the net thrust points at the centre.

The flow
--------
FL3: on the family ``nu = j_r`` and every allocation with ``B u = nu`` keeps the tracking
exact, so the allocator only chooses where along the family to move:
``delta' = Omega - (1 - r) alpha'``, with ``alpha'`` the allocator's output at the family state
of angle ``delta``.  The flow is rotation invariant, so it is evaluated at ``t = 0``.  For the
minimum-norm ``pinv`` the steady input ``u* = (0, 0, Omega/(1 - r))`` solves ``B u = nu``
exactly, and ``pinv`` returns ``u*`` minus its component along the null vector ``n`` of ``B``:
``delta' = Omega n_3^2 / |n|^2 > 0`` -- never zero while both propellers turn, so the split
drifts until one thrust is alone (``delta = theta``).  A weighted pinv gives
``Omega w_3^2 n_3^2 / sum_i w_i^2 n_i^2``.  ``nullspace`` and ``gait`` return ``u*`` at
``delta = 0`` and pull back to it; a bound of ``qp`` stops the drift where it becomes active.

FL4: the family is two-dimensional, ``(delta, delta')``: the state follows from ``q(delta)``,
``q' = q'(delta) delta'`` and ``phi' = Omega - delta'`` (this keeps the jerk on the reference),
and the allocator sets ``delta'' = -(1 - r) alpha''``.  The gait loop has no family (phi is
prescribed): ``delta = 0`` and nothing drifts.

Any periodic path
-----------------
Off the circle (``reference.kind = fourier``) the family still exists -- ``q(delta, t)`` now
under ``|a_r(t)|``, and ``delta = beta(t) - phi`` with ``beta`` the direction of the
reference acceleration -- but its flow ``delta' = beta'(t) - (1 - r) alpha'`` depends on t,
periodically.  The drift is slow against the period, so first-order averaging applies: the
slow flow is ``delta_bar' = <f(delta_bar, t)>`` (the period average, :class:`SlowFlow`) and
``delta = delta_bar + w(delta_bar, t)`` with ``w`` the zero-mean antiderivative of
``f - <f>``.  On the circle ``f`` does not depend on t, ``w = 0``, and the average is ``f``.

Under mismatch
--------------
With ``plant.*`` set the controller allocates with its model and the plant integrates the
true parameters.  Mass, K_F and theta keep the loop rotation-equivariant, so on the circle it
is still autonomous in the rotating frame: ``y' = F(y)``, ``y = (xi, psi)`` with ``xi`` the
2n error coordinates (:mod:`analysis.frames`, accelerations from the controller's model).
The split is slow (|f| ~ 5e-4 rad/s against error poles near -1), so the errors sit on a slow
manifold ``xi = h(psi)``, invariant: ``F_xi(h(psi), psi) = h'(psi) f(psi)`` with
``f = F_psi(h(psi), psi)``.  Matched, ``h = 0`` and ``f`` is the flow above.  A scalar
mismatch (equal ``plant.k_f``, no ``plant.theta``) makes the plant's acceleration ``c`` times
the model's, ``c = m K_p / (m_p K)``: then ``h`` is constant -- the steady error of
``p'' = c b``, ``b' = nu``, whose orbit gain is ``H(i Omega) = c d(s) / (s^3 + k1 s^2 +
c (k2 s + k3))`` -- and the controller flies the family of a model acceleration
``|H| a_c / c`` instead of ``a_c``; pinv's rate is the null-space formula there (a larger
level, more propeller speed, a slower drift: plant.mass x1.1 gives -4.1 %).  An asymmetric
K_F or a different theta makes ``h`` depend on psi (the orbit's lag changes along the
family); the invariance equation is then solved by collocation, and the recorded split
(the angle of the net thrust from the mid line) moves at its derivative along F, which is
not psi's rate.  Equilibria of F inside the family, with the eigenvalues of its Jacobian,
say whether an allocator (``nullspace``) still holds the split, and where.  A different
inertia ratio r breaks the equivariance: the model's mid line turns against the plant's at
``(r_p - r) alpha'``, no orbit is a relative equilibrium and nothing holds the split.

Everything here evaluates the real loop (the loop's problem plus the allocator, through the
public :class:`~tiltalloc.alloc.ClosedLoop`), so it applies to any registered allocator; the
family's layout comes from the loop's spec (``split_order``), never from which loop it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tiltalloc.alloc.errors import ConfigError, SimulationError
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.plotting import finish_layout
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop, simulate
from tiltalloc.alloc.status import Status

from .frames import Family, central_jacobian, is_relative_equilibrium

__all__ = ["Family", "DriftAnalysis", "drift_analysis", "drift_rate", "weight_sweep",
           "SlowFlow", "N_AVERAGE", "MismatchDrift", "mismatch_drift", "plant_mismatch",
           "matched_scenario", "PLANT_KEYS"]

# points per period of the average of f(delta, t) (trapezoid: exact for harmonics below this)
N_AVERAGE = 48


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
        from numpy.polynomial import chebyshev as C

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

    Theory (module docstring): ``f = Omega w3^2 n3^2 / (n1^2 + n2^2 + w3^2 n3^2)``, so a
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
        ``|pred - sim| / sim`` for ``q1`` and ``q2`` at ``times``.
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
            "rate_at_start": self.rate_at_start, "rate_curve": self.rate_curve,
            "end_state": self.end_state, "weights": self.weights,
            "sim_status": self.sim_status,
            "prediction_valid_until": self.prediction_valid_until, "drifts": self.drifts,
            "reference_kind": self.reference_kind, "period": self.period,
            "slow_flow": ("the period average of f(delta, t) over the reference's period"
                          if self.reference_kind != "circle" else "f(delta), exact (the "
                          "circle's flow does not depend on t)") + (
                              "" if self.mismatch_flow is None else
                              f"; plant mismatch: {self.mismatch_flow} flow"),
        })

    def plot(self, fig=None):
        """omega^2 predicted vs simulated, and the drift rate over the family."""
        import matplotlib.pyplot as plt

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
    cl, fam = ClosedLoop(sc), Family.of(sc)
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
        # manifold, not on the model's family (see *Under mismatch*)
        try:
            sf = _MismatchFlow(sc)
            fam = _MismatchFamily(fam, sf)
            flow_kind = ("mismatch (first-order manifold F_xi = 0: the split mode is not "
                         "slow; exact at the equilibria)" if sf.first_order else "mismatch")
        except (SimulationError, ValueError, np.linalg.LinAlgError):
            sf = SlowFlow(cl, fam)
            flow_kind = "matched (the mismatched slow manifold was not found)"
    sf.tabulate()
    dt = sc.get("sim.dt")
    every = max(1, int(round(1.0 / dt)))  # one row per second is plenty for a slow drift
    res = simulate(sc, duration=t_end, every=every)
    t_sim = res.t
    q1s, q2s = res.q1, res.q2
    d_sim = res["split"]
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
        sol = solve_ivp(rhs, (t0, t_end), y0, method="DOP853", rtol=1e-10, atol=1e-12,
                        events=hit_edge, dense_output=True)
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
        for k, qi, qs in (("q1", 0, q1s), ("q2", 1, q2s)):
            if qp is None or not have_sim or qs[j] == 0:
                rel[k].append(None)
            else:
                rel[k].append(float(abs(qp[qi] - qs[j]) / abs(qs[j])))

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
                         sc.get("reference.kind"), float(fam.period), flow_kind)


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
    from tiltalloc.alloc.allocators import available_allocators

    return available_allocators()


# --- plant/controller mismatch ---------------------------------------------------------------

#: the plant-side keys that make the plant differ from the controller's model (realism issue)
PLANT_KEYS = ("plant.mass", "plant.k_f", "plant.inertia_top", "plant.inertia_bottom",
              "plant.theta")


def plant_mismatch(scenario: Scenario) -> dict[str, Any]:
    """The ``plant.*`` keys the scenario sets (``None`` ones mean the controller's model)."""
    return {k: scenario.get(k) for k in PLANT_KEYS if scenario.get(k) is not None}


def matched_scenario(scenario: Scenario) -> Scenario:
    """The same scenario with the plant equal to the controller's model."""
    import copy

    data = copy.deepcopy(scenario.data)
    for k in PLANT_KEYS:
        data["plant"][k.partition(".")[2]] = None
    return Scenario(data, list(scenario.overrides))


def _newton(fun, z0: np.ndarray, tol: float = 1e-12, max_iter: int = 30,
            jac: list | None = None) -> tuple[np.ndarray, bool]:
    """Newton's method with a central-difference Jacobian; (z, converged).

    With ``jac`` (a list, empty or holding the Jacobian of a neighbouring solve) it is a
    chord method for warm-started solves along a manifold: the Jacobian is kept while the
    residual at least halves each step (a chord step costs one evaluation of ``fun``, a
    fresh Jacobian 2n of them) and carried to the next solve.  Without it every step has a
    fresh Jacobian: the equilibrium search keeps Newton's own basins.
    """
    z = np.array(z0, dtype=float)
    J = jac[0] if jac else None
    prev = math.inf
    if jac is not None:
        max_iter *= 2  # chord steps are cheap, and may take a few more
    for _ in range(max_iter):
        r = fun(z)
        if not np.all(np.isfinite(r)):
            return z, False
        nr = float(np.linalg.norm(r))
        if J is None or jac is None or nr > 0.5 * prev:
            J = central_jacobian(fun, z)
        prev = nr
        try:
            dz = np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            return z, False
        z = z - dz
        if jac is not None:
            jac[:] = [J]
        if np.linalg.norm(dz) <= tol * max(1.0, np.linalg.norm(z)):
            return z, bool(np.all(np.isfinite(fun(z))))
    return z, False


class _SlowManifold:
    """The loop in the rotating frame, ``y' = F(y)`` with ``y = (xi, psi[, psi'])``: the
    fast error coordinates ``xi`` solved onto the split's slow manifold (module docstring,
    *Under mismatch*)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.cl, self.fam = ClosedLoop(sc), Family.of(sc)
        self.loop = self.cl.loop
        self.n = 2 * self.loop.order
        self.k = self.loop.split_order
        self._warm: np.ndarray | None = None
        self._jac: list = []  # the fast coordinates' Jacobian, carried between points
        self._lag = 0.0
        self.first_order_only = False

    def field(self, y: np.ndarray) -> np.ndarray:
        from .frames import rotating_field

        return rotating_field(self.cl, self.fam, y, 0.0)

    def _base(self, psi: float) -> np.ndarray:
        from .frames import n_coordinates

        # the family point of split psi is y = (0, psi): exact tracking, no split rate
        y = np.zeros(n_coordinates(self.loop))
        y[self.n] = float(psi)
        return y

    def point(self, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """``y = (h(psi), psi[, 0])`` with ``F_xi = 0`` (first order) and ``F`` there."""
        y = self._base(psi)
        n = self.n

        def fast(z):
            yy = y.copy()
            yy[:n] = z
            return self.field(yy)[:n]

        z0 = self._warm if self._warm is not None else y[:n]
        z, ok = _newton(fast, z0, jac=self._jac)
        if not ok:
            z, ok = _newton(fast, y[:n])
        if not ok:
            raise SimulationError(f"the fast error coordinates have no quasi-steady state at "
                                  f"psi = {psi:.4g} rad (Newton did not converge)", None)
        self._warm = z
        y[:n] = z
        return y, self.field(y)

    def _solve(self, psi: float, slope: np.ndarray | None, z0: np.ndarray) -> np.ndarray:
        """The fast coordinates at ``psi`` with ``F_xi = slope * F_psi`` (the invariance
        equation with ``h'(psi) = slope``; ``None``: ``F_xi = 0``, first order)."""
        y = self._base(psi)
        n = self.n

        def res(z):
            yy = y.copy()
            yy[:n] = z
            F = self.field(yy)
            return F[:n] if slope is None else F[:n] - slope * F[n]

        z, ok = _newton(res, z0)
        if not ok:
            raise SimulationError(f"the invariance equation has no solution at psi = "
                                  f"{psi:.4g} rad (Newton did not converge)", None)
        y[:n] = z
        return y

    def invariant_point(self, psi: float, width: float = 0.05, nodes: int = 7,
                        max_iter: int = 40) -> np.ndarray:
        """The point of the (exactly) invariant slow manifold at ``psi``.

        Solves ``F_xi(h(psi), psi) = h'(psi) F_psi(h(psi), psi)`` by collocation: ``h`` a
        Chebyshev polynomial on ``[psi - width, psi + width]``, fixed-point iteration from
        the first-order ``F_xi = 0`` (each sweep contracts by about ``|h'| |dF_psi/dxi| /
        |lambda_fast|``, ~0.1 here).  First-order family only (FL3); for FL4 the first-order
        point is returned.
        """
        if self.k != 1:
            return self.point(psi)[0]
        warm = self._warm
        while True:  # near the family's edge the manifold ends: a narrower stencil
            try:
                return self._invariant_point(psi, width, nodes, max_iter)
            except SimulationError:
                if width < 1e-4:
                    raise
                width *= 0.25
                self._warm = warm

    def _invariant_point(self, psi: float, width: float, nodes: int, max_iter: int
                         ) -> np.ndarray:
        from numpy.polynomial import chebyshev as C

        n = self.n
        x = psi + width * np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)
        Z = np.array([self.point(float(p))[0][:n] for p in x])
        u = (x - psi) / width

        def deriv(Z, at):
            return C.chebval(at, C.chebder(C.chebfit(u, Z, nodes - 1))).T / width

        for _ in range(max_iter):
            D = deriv(Z, u)
            Z1 = np.array([self._solve(float(p), D[i], Z[i])[:n] for i, p in enumerate(x)])
            change = float(np.max(np.abs(Z1 - Z)))
            Z = Z1
            if change < 1e-12 * max(1.0, float(np.max(np.abs(Z)))):
                break
        z0 = C.chebval(0.0, C.chebfit(u, Z, nodes - 1))
        return self._solve(psi, deriv(Z, np.array([0.0]))[0], z0)

    def split_rate(self, y: np.ndarray) -> float:
        """The recorded split's rate at ``y``: its derivative along the field."""
        F = self.field(y)
        eps = 1e-6 / max(1e-300, float(np.linalg.norm(F)))
        return (self.split(y + eps * F) - self.split(y - eps * F)) / (2 * eps)

    def rate(self, psi: float, fallback: bool = False) -> tuple[float, float, np.ndarray]:
        """Slow rate of the recorded split at ``psi``: on the first-order manifold
        (``F_xi = 0``, its split moving as ``(d split / d psi) psi'``) and on the invariant
        one (:meth:`invariant_point`); and the invariant point.  Under an asymmetric
        mismatch the orbit's lag changes with psi, so the split's rate is not psi's."""
        y0, F0 = self.point(psi)
        h = 1e-5
        warm = self._warm
        sp = self.split(self.point(psi + h)[0])
        sm = self.split(self.point(psi - h)[0])
        self._warm = warm
        first = (sp - sm) / (2 * h) * float(F0[-1])
        if self.k != 1:  # second order: delta'' at delta' = 0
            return first, first, y0
        try:
            y = self.invariant_point(psi)
        except SimulationError:
            if not fallback:
                raise
            self.first_order_only = True  # no slow manifold here: first order it is
            return first, first, y0
        return first, self.split_rate(y), y

    def split(self, y: np.ndarray) -> float:
        """The simulator's ``split`` column at ``y``: the angle of the net thrust from the
        mid line, from the propellers' speeds (the controller's theta, as recorded)."""
        from .frames import to_world

        x = to_world(self.loop, self.fam, y, 0.0)
        ix = self.loop.index
        q = np.array([x[ix["omega1"]] ** 2, x[ix["omega2"]] ** 2])
        return float(self.fam.delta_of_q(q[0], q[1]))

    def psi_at_split(self, delta: float) -> float:
        """The slow coordinate psi whose manifold point has the recorded split ``delta``
        (psi differs from it by the orbit's steady lag under mismatch)."""
        # psi may pass theta: the plant's thrust lags the model's mid line by the orbit's
        # steady lag, so psi = split + lag
        edge = 0.5 * math.pi * (1.0 - 1e-6)
        psi = float(delta) + self._lag  # start from the last point's lag
        for _ in range(60):
            y, _ = self.point(psi)
            err = float(delta) - self.split(y)
            if abs(err) < 1e-13:
                self._lag = psi - float(delta)
                return psi
            h = 1e-6 if psi < 0 else -1e-6  # step inwards
            yp, _ = self.point(psi + h)
            slope = (self.split(yp) - self.split(y)) / h
            step = err / (slope if abs(slope) > 1e-6 else 1.0)
            # damped: the lag can be large (a propeller far weaker than the model's)
            psi = float(np.clip(psi + float(np.clip(step, -0.05, 0.05)), -edge, edge))
        if abs(err) > 1e-9:
            raise SimulationError(f"no point of the slow manifold has the split {delta:.4g} "
                                  f"rad (closest {delta - err:.4g})", None)
        return psi

    def equilibrium(self, psi0: float) -> dict[str, Any] | None:
        """The full loop's equilibrium near the manifold point at ``psi0`` (Newton on all of
        F), with its eigenvalues; None if there is none nearby."""
        y0, _ = self.point(psi0)
        y, ok = _newton(self.field, y0)
        th = self.fam.theta
        if not ok or not abs(y[self.n]) < th + 1.0:
            return None
        try:
            s = self.split(y)
        except (ValueError, np.linalg.LinAlgError):
            return None
        if not abs(s) < th:
            return None
        eig = np.linalg.eigvals(central_jacobian(self.field, y))
        top = float(np.max(eig.real))
        return {"split": s, "psi": float(y[self.n]), "stable": bool(top < -1e-9),
                "max_real_eigenvalue": top,
                "position_error": float(np.hypot(y[0], y[1])),
                "residual": float(np.linalg.norm(self.field(y)))}


class _MismatchFlow:
    """The recorded split's slow flow under mismatch, tabulated over the family (Chebyshev
    interpolants of its rate and of q1, q2 on the invariant slow manifold), in the shape
    :func:`drift_analysis` integrates (:class:`SlowFlow`'s call and ``oscillation``)."""

    def __init__(self, sc: Scenario, degree: int = 32):
        from numpy.polynomial import chebyshev as C

        sm = _SlowManifold(sc)
        self.fam, self.order = sm.fam, 1
        self.edge = sm.fam.theta * 0.995  # the manifold point needs both speeds > 0
        x = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        rate, q1, q2, first, q1f, q2f = (np.empty(len(x)) for _ in range(6))
        # continuation from the centre out to each edge: near an edge the model's family
        # point is no start for Newton (a speed there is imaginary), the neighbour's is
        sm.psi_at_split(0.0)
        centre, lag = sm._warm, sm._lag
        up = [i for i in np.argsort(x) if x[i] >= 0]
        down = [i for i in np.argsort(-x) if x[i] < 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            for side in (up, down):
                sm._warm, sm._lag = centre, lag
                for i in side:
                    psi = sm.psi_at_split(float(self.edge * x[i]))
                    f1, f, y = sm.rate(psi, fallback=True)
                    sm._warm = y[:sm.n].copy()
                    w = self._speeds(sm, y)
                    rate[i], q1[i], q2[i] = f, w[0] ** 2, w[1] ** 2
                    first[i], q1f[i], q2f[i] = f1, *(self._speeds(sm, sm.point(psi)[0]) ** 2)
        # a split-holding allocator's split mode is as fast as the errors: no invariant slow
        # manifold, but the first-order one still passes through its equilibria exactly
        self.first_order = sm.first_order_only
        if self.first_order:  # one manifold for every node, or the table is not smooth
            rate, q1, q2 = first, q1f, q2f
        dom = [-self.edge, self.edge]
        fit = C.Chebyshev.fit
        self._rate = fit(self.edge * x, rate, degree, domain=dom)
        self._q = [fit(self.edge * x, q1, degree, domain=dom),
                   fit(self.edge * x, q2, degree, domain=dom)]

    @staticmethod
    def _speeds(sm: _SlowManifold, y: np.ndarray) -> np.ndarray:
        from .frames import to_world

        x = to_world(sm.loop, sm.fam, y, 0.0)
        ix = sm.loop.index
        return np.array([x[ix["omega1"]], x[ix["omega2"]]])

    def __call__(self, delta: float, ddelta: float = 0.0) -> tuple[float, int]:
        return float(self._rate(delta)), int(Status.OK)

    def oscillation(self, delta: float, t: float, ddelta: float = 0.0) -> float:
        return 0.0  # the circle: no periodic part

    def tabulate(self) -> None:
        """Already tabulated."""

    def q(self, delta, t=0.0) -> np.ndarray:
        d = np.asarray(delta, dtype=float)
        return np.array([np.maximum(self._q[0](d), 0.0), np.maximum(self._q[1](d), 0.0)])


class _MismatchFamily:
    """The controller's :class:`Family` with the squared speeds of the mismatched loop's
    slow manifold (the plant flies a different level and lag than the model's family)."""

    def __init__(self, fam: Family, flow: _MismatchFlow):
        self._fam, self._flow = fam, flow

    def __getattr__(self, name):
        return getattr(self._fam, name)

    def q(self, delta, t=0.0) -> np.ndarray:
        return self._flow.q(delta, t)


@dataclass
class MismatchDrift:
    """The split's slow flow when the plant differs from the controller's model.

    Attributes
    ----------
    mismatch : dict
        The ``plant.*`` keys set.
    applicable : bool
        Whether the orbit is still a relative equilibrium (mass, k_f, theta: yes; a different
        inertia ratio r: no, see ``reason``).
    delta : float
        The split (the simulator's ``split`` column) the rate is evaluated at.
    rate, rate_matched : float
        The split's slow rate ``d^k delta`` at ``delta`` under the mismatch and in the
        matched loop (rad/s; FL4: rad/s^2 at ``delta' = 0``).
    rate_ratio : float
        ``rate / rate_matched``; ``change`` says ``faster``, ``slower`` or ``unchanged``.
    rate_first_order : float
        The first-order (quasi-steady) rate; ``|rate - rate_first_order|`` estimates the
        theory's error.
    exact : bool
        True for a scalar mismatch (``plant.k_f`` equal, ``plant.theta`` unset): the
        manifold is then exactly invariant and ``rate`` exact.
    psi, position_error : float
        On the slow manifold at ``delta``: the split coordinate ``psi = beta - phi`` (which
        differs from ``delta`` by the orbit's steady lag) and the steady position error [m].
    equilibrium : dict or None
        The stable (or, failing that, any) equilibrium of the full loop inside the family:
        ``split``, ``psi``, ``stable``, ``max_real_eigenvalue``, ``position_error``.
    holds : bool
        Whether the loop holds the split: it has a stable equilibrium inside the family.
    """

    scenario: str
    loop: str
    allocator: str
    mismatch: dict[str, Any]
    applicable: bool
    reason: str
    delta: float = math.nan
    rate: float = math.nan
    rate_matched: float = math.nan
    rate_first_order: float = math.nan
    exact: bool = False
    psi: float = math.nan
    position_error: float = math.nan
    equilibrium: dict[str, Any] | None = None
    equilibria: list[dict[str, Any]] = field(default_factory=list)
    holds: bool = False
    order: int = 1
    rate_note: str = ""
    curve: dict[str, list[float]] = field(default_factory=dict, repr=False)

    @property
    def rate_ratio(self) -> float:
        if not (math.isfinite(self.rate) and self.rate_matched):
            return math.nan
        return self.rate / self.rate_matched

    @property
    def change(self) -> str:
        r = self.rate_ratio
        if not math.isfinite(r):
            return "n/a"
        if abs(r - 1.0) < 1e-6:
            return "unchanged"
        return "faster" if abs(self.rate) > abs(self.rate_matched) else "slower"

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "mismatch": self.mismatch, "applicable": self.applicable, "reason": self.reason,
            "order": self.order, "delta": self.delta, "rate": self.rate,
            "rate_matched": self.rate_matched, "rate_ratio": self.rate_ratio,
            "change": self.change, "rate_first_order": self.rate_first_order,
            "exact": self.exact, "psi": self.psi, "position_error": self.position_error,
            "equilibrium": self.equilibrium, "equilibria": self.equilibria,
            "holds": self.holds, "rate_note": self.rate_note, "curve": self.curve,
            "how": "the full loop's field F in the rotating frame (y = (xi, psi)); the "
                   "slow manifold xi = h(psi) from the invariance equation F_xi(h, psi) = "
                   "h'(psi) F_psi (Chebyshev collocation about psi, started from F_xi = 0); "
                   "the recorded split's rate is its derivative along F there; equilibria "
                   "by Newton on all of F, stability from its Jacobian's eigenvalues",
        })

    def plot(self, fig=None):
        """The split's slow rate over the family, mismatched against matched."""
        import matplotlib.pyplot as plt

        if fig is None:
            fig = plt.figure(figsize=(6, 4))
        ax = fig.subplots()
        c = self.curve
        if c:
            ax.plot(c["split"], c["rate"], label="mismatched plant")
            ax.plot(c["split_matched"], c["rate_matched"], "--", label="matched")
        if self.equilibrium is not None:
            ax.plot([self.equilibrium["split"]], [0.0], "ko" if self.equilibrium["stable"]
                    else "kx", label="equilibrium")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel(r"split $\delta$ [rad]")
        ax.set_ylabel(r"$\dot\delta$ [rad/s]" if self.order == 1
                      else r"$\ddot\delta$ [rad/s$^2$]")
        ax.set_title(f"{self.scenario} + {self.allocator}: "
                     + ", ".join(f"{k}={v}" for k, v in self.mismatch.items()), fontsize=9)
        ax.legend(fontsize=8)
        finish_layout(fig)
        return fig


def _scalar_mismatch(sc: Scenario) -> bool:
    p = sc.data["plant"]
    kf = p.get("k_f")
    return (p.get("theta") is None and (kf is None or kf[0] == kf[1])
            and sc.plant.r == sc.vehicle.r)


def mismatch_drift(scenario: str | Scenario, allocator: str | None = None,
                   overrides: list[str] | dict | None = None, delta: float = 0.0,
                   n_curve: int = 21, matched: bool = True) -> MismatchDrift:
    """Predict the split's drift when the plant differs from the controller's model.

    The controller allocates with its model (``[vehicle]``), the plant integrates the true
    parameters (``plant.mass``, ``plant.k_f``, ``plant.inertia_*``, ``plant.theta``).  The
    prediction comes from the full loop's field in the rotating frame (the same
    :class:`~tiltalloc.alloc.ClosedLoop` and :class:`Family` pieces as
    :func:`drift_analysis`), not from a simulation:

    - the rate of the split at ``delta`` on the slow manifold, against the matched loop's at
      the same split (for ``pinv``: does the drift speed up or slow down, and by how much);
    - the equilibria of the full loop inside the family and their stability (for
      ``nullspace``: does it still hold the split, and where).

    Parameters
    ----------
    scenario : str or Scenario
    allocator : str, optional
        Default the scenario's.
    overrides : list of str or dict, optional
        ``--set`` assignments, e.g. ``{"plant.mass": 1.1}``.
    delta : float
        The split (the ``split`` column, rad) at which to compare the rates.
    n_curve : int
        Points of the rate curve over the family (0: none).
    matched : bool
        Also derive the matched loop's rate and curve, to compare with (False: skip them,
        ``rate_matched`` is NaN; a caller that needs only the rate and the verdict).

    Returns
    -------
    MismatchDrift

    Raises
    ------
    ConfigError
        A reference other than the circle (the mismatched orbit is then no relative
        equilibrium; the periodic case is not derived).
    """
    from .frames import require_relative_equilibria

    sc = resolve_scenario(scenario, allocator, overrides)
    require_relative_equilibria(sc, "the mismatch drift prediction")
    loop = sc.loop
    mm = plant_mismatch(sc)
    base = dict(scenario=sc.name, loop=loop.name, allocator=sc.allocator_name, mismatch=mm,
                order=loop.split_order)
    if loop.split_order == 0:
        return MismatchDrift(**base, applicable=False, holds=True, reason=(
            "the tilt is prescribed: no family, nothing drifts (a mismatch only moves the "
            "steady tracking error)"))
    r, r_p = sc.vehicle.r, sc.plant.r
    if not math.isclose(r, r_p, rel_tol=1e-12):
        W = Family.of(sc).omega
        rate = (r_p - r) * W / (1.0 - r_p)
        return MismatchDrift(**base, applicable=False, holds=False, reason=(
            f"the plant's inertia ratio r = {r_p:.4g} differs from the model's {r:.4g}: the "
            "controller's mid line (1 - r) alpha turns against the plant's at "
            f"(r_p - r) alpha' = {rate:+.3g} rad/s, so no orbit is a relative equilibrium "
            "and no allocator holds the split; the loop loses tracking once that angle is "
            "large"))
    sm = _SlowManifold(sc)
    sm0 = _SlowManifold(matched_scenario(sc)) if matched else None
    th = sm.fam.theta
    if not abs(delta) < th:
        raise ConfigError(f"delta={delta:g} is outside the family |delta| < theta = {th:.4g}")
    with np.errstate(divide="ignore", invalid="ignore"):  # probes past a stopped propeller
        return _mismatch(sc, sm, sm0, base, delta, n_curve)


def _mismatch(sc, sm, sm0, base, delta, n_curve) -> MismatchDrift:
    th = sm.fam.theta
    psi = sm.psi_at_split(delta)
    if sm.k != 1:
        # FL4: the family is (delta, delta') and at delta' = 0 pinv's delta'' vanishes --
        # its drift runs on the delta' the transient leaves; a rate to compare needs the
        # two-dimensional slow flow, which is not derived here
        y = sm.point(psi)[0]
        f1 = f = f0 = math.nan
    else:
        f1, f, y, f0 = _rates(sm, sm0, psi, delta)
    return _finish(sc, sm, sm0, base, delta, n_curve, th, psi, f1, f, f0, y)


def _rates(sm, sm0, psi, delta):
    try:
        f1, f, y = sm.rate(psi)
    except (SimulationError, ValueError):
        # no slow manifold: the split mode is as fast as the errors (a split-holding
        # allocator), so there is no slow rate to give -- its equilibrium is the answer
        y = sm.point(psi)[0]
        f1, f = math.nan, math.nan
    f0 = math.nan
    if sm0 is not None:
        try:
            _, f0, _ = sm0.rate(sm0.psi_at_split(delta))
        except (SimulationError, ValueError):
            pass
    return f1, f, y, f0


def _finish(sc, sm, sm0, base, delta, n_curve, th, psi, f1, f, f0, y) -> MismatchDrift:
    # the rate curve over the family, and the equilibria where it changes sign
    grid = np.linspace(-th, th, max(n_curve, 2) + 2)[1:-1] * 0.98 if n_curve else []
    curve = {"split": [], "rate": [], "split_matched": [], "rate_matched": []}
    psis, rates = [], []
    sm._warm = None
    for p in grid:
        try:
            yy, F = sm.point(float(p))
            s = sm.split(yy)
        except (SimulationError, ValueError):
            continue
        psis.append(float(p))
        rates.append(float(F[-1]))
        curve["split"].append(s)
        curve["rate"].append(float(F[-1]))
    if sm0 is not None:
        sm0._warm = None
        for p in grid:
            try:
                yy, F = sm0.point(float(p))
            except (SimulationError, ValueError):
                continue
            curve["split_matched"].append(sm0.split(yy))
            curve["rate_matched"].append(float(F[-1]))
    starts = [psi] + [0.5 * (psis[i] + psis[i + 1]) for i in range(len(psis) - 1)
                      if rates[i] == 0.0 or rates[i] * rates[i + 1] < 0]
    eqs: list[dict[str, Any]] = []
    for p0 in starts:
        sm._warm = None
        try:
            e = sm.equilibrium(p0)
        except (SimulationError, ValueError):
            e = None
        if e is not None and not any(abs(e["psi"] - o["psi"]) < 1e-8 for o in eqs):
            eqs.append(e)
    stable = [e for e in eqs if e["stable"]]
    eq = (min(stable, key=lambda e: abs(e["split"] - delta)) if stable
          else (eqs[0] if eqs else None))
    holds = bool(stable)
    if holds:
        why = (f"holds the split: a stable equilibrium at split {eq['split']:+.4g} rad "
               f"(slowest mode {eq['max_real_eigenvalue']:+.3g})")
    elif eqs:
        why = f"does not hold the split: its equilibrium at split {eq['split']:+.4g} is unstable"
    else:
        why = "does not hold the split: no equilibrium inside the family, the split drifts"
    note = "" if sm.k == 1 else (
        "no rate: the family is (delta, delta') and at delta' = 0 the split's delta'' "
        "vanishes; the drift runs on the delta' the transient leaves, and the "
        "two-dimensional slow flow under mismatch is not derived")
    if sm.k == 1 and not math.isfinite(f):
        note = ("no slow rate: the split mode is as fast as the errors here (no slow "
                "manifold); the equilibrium is the answer")
    return MismatchDrift(**base, applicable=True, reason=why, delta=float(delta), rate=f,
                         rate_matched=f0, rate_first_order=f1, exact=_scalar_mismatch(sc),
                         psi=float(psi), position_error=float(np.hypot(y[0], y[1])),
                         equilibrium=eq, equilibria=eqs, holds=holds, rate_note=note,
                         curve=curve)
