"""Issue 23, part 1: the Floquet analysis of the closed loop on its periodic orbit.

References are independent of the code under test: the rotating-frame Jacobian of today's
linear analysis (a different chart and code path: ``analysis.linear``), the designed poles
(roots of the gains' polynomial, numpy), finite differences of whole runs (scipy's
``solve_ivp`` at tight tolerance), and the 3-D design's (s + 2)^3.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import load_scenario

T = 2.0 * math.pi


@pytest.fixture(scope="module")
def fl3_pinv():
    from tiltalloc.analysis.floquet import floquet_analysis

    return floquet_analysis("fl3", "pinv")


@pytest.fixture(scope="module")
def gait():
    from tiltalloc.analysis.floquet import floquet_analysis

    return floquet_analysis("gait")


def _today(name, allocator, delta):
    from tiltalloc.analysis.linear import rotating_jacobian

    A, _ = rotating_jacobian(name, allocator, delta=delta)
    return np.linalg.eigvals(A)


def _check_circle(res, lam, gains):
    """Today's eigenvalues lam (rotating frame): the designed poles +- i Omega, matched as
    analysis.linear matches them, and the extra (split) mode(s).  A simple extra mode
    gives its multiplier to 1e-6; each cluster of tracking poles its geometric mean to 1e-6
    (relative), and each tracking multiplier is within 1e-3 of one exp(lambda T)."""
    from scipy.optimize import linear_sum_assignment

    p = np.roots(np.concatenate([[1.0], gains]))
    expected = np.concatenate([p + 1j, p - 1j])   # Omega = 1 rad/s on the paper's circle
    r, c = linear_sum_assignment(np.abs(expected[:, None] - lam[None, :]))
    track_lam = lam[c]
    extra = np.delete(lam, c)
    isolated = all(np.min(np.abs(expected - z)) > 0.05 for z in extra)
    if isolated:
        assert np.allclose(np.sort(res.null.real), np.sort(np.exp(extra * T).real), rtol=0,
                           atol=1e-6)
        tr = res.tracking
        gm = np.exp(np.mean(np.log(tr.astype(complex))))
        assert abs(gm / np.exp(np.mean(track_lam) * T) - 1) < 1e-6
    else:  # the extra mode sits in the tracking cluster (nullspace's hold gain 1): together
        gm = np.exp(np.mean(np.log(res.multipliers.astype(complex))))
        assert abs(gm / np.exp(np.mean(lam) * T) - 1) < 1e-6
    for z in res.tracking:
        assert np.min(np.abs(np.exp(lam * T) - z)) < 1e-3


@pytest.mark.slow  # the orbit of FL3 + pinv (12-40 s on a shared machine)
def test_fl3_pinv_reproduces_the_rotating_frame_eigenvalues(fl3_pinv):
    res = fl3_pinv
    assert res.frozen and res.labels.count("null space") == 1
    psi = res.drift["at_orbit_start"][0]
    _check_circle(res, _today("fl3", "pinv", psi), [3.0, 3.0, 1.0])
    # the designed poles, an analytic reference: (s + 1)^3 on both axes -> exp(-T), six times
    gm = np.exp(np.mean(np.log(res.tracking.astype(complex))))
    assert abs(gm / math.exp(-T) - 1) < 1e-6


@pytest.mark.slow  # shares the orbit above
def test_fl3_pinv_drifts_at_the_drift_analysis_rate(fl3_pinv):
    """pinv's split drifts: the change over one period is the drift flow's (today's
    rate from the family, frames.Family.flow) times the period, to first order."""
    from tiltalloc.alloc.scenario import resolve_scenario
    from tiltalloc.alloc.simulator import ClosedLoop
    from tiltalloc.analysis.frames import Family

    sc = resolve_scenario("fl3", "pinv")
    psi = fl3_pinv.drift["at_orbit_start"][0]
    rate = Family.of(sc).flow(ClosedLoop(sc), psi)[0]
    assert fl3_pinv.drifts
    assert abs(fl3_pinv.drift["per_period"][0] / (rate * T) - 1) < 0.05


def test_gait_has_only_tracking_multipliers_at_the_designed_pole(gait):
    assert gait.labels == ["tracking"] * 4 and not gait.frozen
    poles = np.roots([1.0, 2.0, 1.0])  # (s + 1)^2, the gait's gains 2, 1
    gm = np.exp(np.mean(np.log(gait.multipliers.astype(complex))))
    assert abs(gm / np.exp(np.mean(poles.real) * T) - 1) < 1e-6


def test_monodromy_against_finite_differences_of_whole_runs(gait):
    """The variational monodromy against central differences of solve_ivp runs (DOP853,
    rtol 1e-12) of the loop's own field from the orbit's start, one per state."""
    sysm = gait.system
    x0 = gait.orbit_start
    n = len(x0)
    M_fd = np.zeros((n, n))
    for j in range(n):
        h = 1e-4 * sysm.scale[j]
        cols = []
        for s in (1.0, -1.0):
            x = x0.copy()
            x[j] += s * h
            sol = solve_ivp(sysm.field, (0.0, gait.period), x, method="DOP853", rtol=1e-12,
                            atol=1e-12 * sysm.scale)
            cols.append(sol.y[:, -1])
        M_fd[:, j] = (cols[0] - cols[1]) / (2 * h)
    err = np.max(np.abs(gait.monodromy - M_fd))
    assert err < 1e-6 * max(1.0, np.max(np.abs(M_fd)))


@pytest.fixture(scope="module")
def fl3_ns():
    from tiltalloc.analysis.floquet import floquet_analysis
    from tiltalloc.analysis.floquet_margins import OrbitLinearisation

    res = floquet_analysis("fl3", "nullspace")
    return res, OrbitLinearisation(res)


@pytest.mark.slow  # the orbit, its linearisation and tight bisections (~40 s)
def test_fl3_nullspace_margins_reproduce_todays_boundaries(fl3_ns):
    """Today's delay, rate and motor-lag boundaries (analysis.sampled on the rotating-frame
    RealLoop at the same split) from the multipliers of the periodic loop."""
    from tiltalloc.analysis import floquet_margins as FM
    from tiltalloc.analysis import sampled as S
    from tiltalloc.analysis.realloop import real_loop

    res, lin = fl3_ns
    rl = real_loop("fl3", "nullspace", delta=res.drift["at_orbit_start"][0])
    lagged = [0, 1]  # the propellers' rates; the tilt rate is not lagged
    assert FM.largest_stable_delay(lin, 100.0) == S.largest_stable_delay(rl, 100.0)
    tau, tau0 = FM.motor_lag_boundary(lin, rel=1e-10), S.motor_lag_boundary(rl, lagged,
                                                                            rel=1e-10)
    assert abs(tau / tau0 - 1) < 1e-6
    f, f0 = FM.lowest_stable_rate(lin, rel=1e-10), S.lowest_stable_rate(rl, rel=1e-10)
    assert abs(f / f0 - 1) < 1e-6


@pytest.mark.slow  # the orbit and four compiled runs at 1 ms steps (~30 s)
def test_the_delay_boundary_holds_in_simulation_from_near_the_orbit(fl3_ns):
    """Predicted on the orbit: stable with k samples of delay at 100 Hz, unstable with k + 1.
    From the orbit's start, 1 cm off, the compiled simulator's error shrinks at k and grows
    at k + 1."""
    from tiltalloc.alloc.simulator import simulate
    from tiltalloc.analysis import floquet_margins as FM

    res, lin = fl3_ns
    k = FM.largest_stable_delay(lin, 100.0)
    assert k is not None and k > 0
    x = [float(v) for v in res.orbit_start]
    sets = ["allocator.name=nullspace", "controller.rate=100", "sim.dt=0.001",
            "sim.duration=100", f"initial.position={x[0] + 0.01!r},{x[1]!r}",
            f"initial.velocity={x[2]!r},{x[3]!r}", f"initial.omega={x[4]!r},{x[5]!r}",
            f"initial.alpha={x[6]!r}"]

    def envelope(delay):
        r = simulate(load_scenario("fl3", sets + [f"controller.delay={delay}"]))
        e, t = r["err"], r.t
        return [float(np.max(e[(t >= a) & (t < a + 10)])) for a in (20.0, 89.0)]

    early, late = envelope(k)
    assert late < early
    early, late = envelope(k + 1)
    assert late > early


@pytest.mark.slow  # two whole Floquet analyses and a reference run per state (~1 min)
def test_fl3_nullspace_isolated_orbit_monodromy_and_reproduction(fl3_ns):
    res, _ = fl3_ns
    assert not res.frozen and np.all(np.abs(res.multipliers) < 1)
    psi = res.drift["at_orbit_start"][0]
    _check_circle(res, _today("fl3", "nullspace", psi), [3.0, 3.0, 1.0])
    sysm = res.system
    x0 = res.orbit_start
    n = len(x0)
    M_fd = np.zeros((n, n))
    for j in range(n):
        h = 1e-5 * sysm.scale[j]
        ends = []
        for s in (1.0, -1.0):
            x = x0.copy()
            x[j] += s * h
            sol = solve_ivp(sysm.field, (0.0, res.period), x, method="DOP853", rtol=1e-12,
                            atol=1e-12 * sysm.scale)
            ends.append(sol.y[:, -1])
        M_fd[:, j] = (ends[0] - ends[1]) / (2 * h)
    assert np.max(np.abs(res.monodromy - M_fd)) < 1e-5 * max(1.0, np.max(np.abs(M_fd)))


@pytest.mark.slow  # FL4's orbit (~40 s)
def test_fl4_pinv_reproduces_the_rotating_frame_eigenvalues():
    from tiltalloc.analysis.floquet import floquet_analysis

    res = floquet_analysis("fl4", "pinv")
    assert res.labels.count("null space") == 2
    psi = res.drift["at_orbit_start"][0]
    lam = _today("fl4", "pinv", psi)
    tr = res.tracking
    track_lam = lam[np.argsort(lam.real)][:len(tr)]
    gm = np.exp(np.mean(np.log(tr.astype(complex))))
    assert abs(gm / np.exp(np.mean(track_lam) * T) - 1) < 1e-6
    assert abs(gm / math.exp(-2.0 * T) - 1) < 1e-6   # (s + 2)^4


def test_ellipse_gets_a_stability_answer():
    from tiltalloc.analysis.floquet import floquet_analysis

    res = floquet_analysis("ellipse")
    assert res.labels.count("tracking") == 6
    assert np.all(np.abs(res.tracking) < 1)
    gm = np.exp(np.mean(np.log(res.tracking.astype(complex))))
    # exact tracking: the designed (s + 1)^3 error dynamics, whatever the path
    assert abs(gm / math.exp(-T) - 1) < 1e-6
    assert "tracking stable" in res.verdict() or "asymptotically" in res.verdict()


class _Linear:
    """A periodic linear loop x' = (A + cos t E) x as a Floquet system (duck-typed), its
    tracking error growing when A's trace is positive."""

    name = scenario_name = loop_name = allocator_name = "linear"
    period = T
    n_null = 0
    null_names: list = []
    null_units: list = []
    drift_tol = 1e-9
    notes: list = []
    decay = 1.0

    def __init__(self, growth):
        self.A = np.array([[growth, 1.0], [-1.0, growth]])
        self.scale = self.tscale = np.ones(2)

    def field(self, t, x):
        return (self.A + math.cos(t) * np.diag([0.3, -0.3])) @ x

    frozen_field = field

    def start(self):
        return np.array([1e-3, 0.0])

    def transient_periods(self):
        return 1

    wrap = fold = freeze_start = staticmethod(lambda x: x)

    def residual(self, xT, x0):
        return xT - x0

    def retract(self, x, d):
        return x + d

    def norm(self, r):
        return float(np.max(np.abs(r)))

    def to_tangent(self, M, x0):
        return M

    def chart(self, x0):
        return np.eye(2)

    def null_coordinates(self, x):
        return np.zeros(0)


def test_a_diverging_loop_is_a_one_line_config_error():
    from tiltalloc.analysis.floquet import shoot

    res = shoot(_Linear(-0.5))  # stable: the orbit is x = 0, multipliers exp(-0.5 T)
    assert np.max(np.abs(res.orbit_start)) < 1e-9
    assert np.allclose(np.prod(res.multipliers).real, math.exp(-1.0 * T), rtol=1e-6)
    with pytest.raises(ConfigError, match="tracking error diverges") as exc:
        shoot(_Linear(0.2))
    assert "\n" not in str(exc.value)


def test_a_reference_that_is_not_periodic_is_one_line_exit_2(run_cli):
    rc, out, err = run_cli("analyze", "tiltrotor-wobble", "--set",
                           f"attitude.period={T * math.sqrt(2)!r}")
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "periodic" in lines[0]


def test_common_period():
    from tiltalloc.analysis.floquet_systems import common_period

    assert common_period([T, T / 3], "x") == pytest.approx(T)
    assert common_period([2.0, 3.0], "x") == pytest.approx(6.0)
    with pytest.raises(ConfigError, match="periodic"):
        common_period([1.0, math.sqrt(2)], "x")


@pytest.mark.slow  # the 3-D loop's compile (cold: minutes) and two analyses
@pytest.mark.parametrize("allocator", ["pinv", "nullspace"])
def test_tiltrotor_multipliers(allocator):
    """(s + 2)^3 on 6 outputs: 18 tracking multipliers at exp(-2 T); pinv's two null-space
    ones at 1, nullspace's inside the unit circle."""
    from tiltalloc.analysis.floquet import floquet_analysis

    res = floquet_analysis("tiltrotor", allocator)
    assert len(res.multipliers) == 20  # the tangent space: 3 attitude numbers, not 4
    assert res.labels.count("tracking") == 18 and res.labels.count("null space") == 2
    gm = np.exp(np.mean(np.log(res.tracking.astype(complex))))
    assert abs(gm / math.exp(-2.0 * T) - 1) < 1e-5
    assert np.all(np.abs(res.tracking) < 1e-5)
    if allocator == "pinv":
        assert np.all(np.abs(res.null - 1) < 1e-4)
    else:
        assert np.all(np.abs(res.multipliers) < 1 - 1e-3)


@pytest.mark.slow  # the 3-D loop's compile when cold
def test_analyze_writes_the_floquet_keys_for_a_3d_scenario(run_cli, tmp_path):
    """Issue 23, item 6: floquet.period, floquet.multipliers ({re, im, label}) and
    floquet.margins in analyze's JSON; the 3-D loop is no longer refused."""
    import json

    out = tmp_path / "a.json"
    rc, text, err = run_cli("analyze", "tiltrotor", "--no-gain-scan", "--json", out)
    assert rc == 0, err
    fl = json.loads(out.read_text())["floquet"]
    assert fl["period"] == pytest.approx(T)
    assert len(fl["multipliers"]) == 20
    assert {"re", "im", "label"} <= set(fl["multipliers"][0])
    assert {m["label"] for m in fl["multipliers"]} == {"tracking", "null space"}
    assert "margins" in fl
    assert "null space multipliers" in text and "verdict" in text
    # the margins of the 3-D loop (no longer "planar loops only so far") and the verdict
    m = fl["margins"]
    # checked against simulation (tests/test_floquet_margins3d.py), but for the whole-input
    # edge and pinv's motor-lag boundary: its null space is unstable with any lag (said)
    assert m["confirmed"] is False and m["unconfirmed"] == ["motor_lag", "gain_whole_input"]
    assert m["largest_stable_delay_samples"] >= 1
    assert "the null space is unstable with any lag" in text
    assert len(m["gain_margins_deviation"]) == 8
    assert fl["scenario_verdict"]["stable"] is True
    assert "largest stable delay at 100 Hz" in text and "simulated from the start" in text


def _period_steps(cl, G, x, period, n, scale):
    """max |x((k+1)T) - x(kT)| / scale for k < n: solve_ivp on the loop's own closed-loop
    field with the whole input scaled by G (not the shooting, its Magnus or its labels);
    inf once the run stops or overflows."""
    out = []
    with np.errstate(all="ignore"):
        for _ in range(n):
            sol = solve_ivp(lambda t, z: cl.derivative(t, z, G * cl.control(t, z)[0]),
                            (0.0, period), x, method="DOP853", rtol=1e-10, atol=1e-10 * scale)
            if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
                return out + [math.inf] * (n - len(out))
            out.append(float(np.max(np.abs(sol.y[:, -1] - x) / scale)))
            x = sol.y[:, -1]
    return out


def test_whole_input_gain_edge_holds_in_simulation(gait):
    """gait + pinv, q2_cmd -> g q2_cmd (the orbit moves with g): just inside the reported
    lower edge a run from near the moved orbit settles back onto a periodic motion; just
    outside, from the same start, it does not settle at all."""
    from tiltalloc.alloc.simulator import ClosedLoop
    from tiltalloc.analysis.floquet_margins import whole_input_gains

    w = whole_input_gains(gait, 1, g_max=16.0)
    assert w["input"] == "q2_cmd" and w["upper"] is None  # stable up to 16
    lo, bad = w["lower"], w["lower_unstable_at"]
    assert bad < lo < 0.5
    sysm = gait.system
    cl = ClosedLoop(sysm.sc)
    x0 = np.array(w["lower_orbit_start"])
    assert np.all(sysm.shift == 0.0)  # the gait loop's state returns to itself
    pert = x0 + 1e-3 * sysm.scale * np.array([1.0, -1.0, 0.5, 0.5])
    inside = _period_steps(cl, np.array([1.0, lo]), pert, gait.period, 25, sysm.scale)
    assert inside[-1] < 0.3 * inside[0] and inside[-1] < 1e-3
    outside = _period_steps(cl, np.array([1.0, bad]), x0, gait.period, 12, sysm.scale)
    assert min(outside[6:]) > 1e-2


def test_margins_report_both_gain_forms_labelled(gait):
    """analyze's floquet.margins: per actuator, the deviation form and the whole-input form,
    each in its own labelled line; the whole-input edges bracket 1 (stable at g = 1)."""
    from tiltalloc.analysis.floquet_margins import orbit_margins

    m = orbit_margins(gait, simulate_checks=False)
    names = ["q1_cmd", "q2_cmd"]
    assert [g["input"] for g in m["gain_margins_deviation"]] == names
    assert [g["input"] for g in m["gain_margins_whole_input"]] == names
    for w in m["gain_margins_whole_input"]:
        lo = w["lower"] if w["lower"] is not None else w["lower_scanned_to"]
        hi = w["upper"] if w["upper"] is not None else w["upper_scanned_to"]
        assert lo < 1.0 < hi
    text = "\n".join(m["lines"])
    for n in names:
        assert f"gain on the deviation (du -> g du, u* kept; on the orbit) at {n}:" in text
        assert f"gain on the whole input (u -> g u, orbit shot at each g) at {n}:" in text
    # each boundary's line says it is on the orbit (issue 26)
    # (the first line is the verdict at the scenario's own combination, itself on the orbit)
    assert m["lines"][0].startswith("scenario's combination     on the orbit at ")
    assert m["lines"][1].startswith("margins (on the orbit)")
    assert "motor lag (on the orbit): stable for tau <" in text
