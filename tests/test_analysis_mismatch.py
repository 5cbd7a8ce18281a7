"""The split's drift under plant/controller mismatch: predicted from the loop's field on the
slow manifold (tiltalloc.analysis.mismatch_drift), checked against full simulations.

Tolerance on the rate: 0.1 %.  The prediction solves the invariance equation of the slow
manifold to ~1e-12 (exact by construction for a scalar mismatch), and the simulated rate is a
quadratic fit over a 20 s window, whose bias on the matched loop (where the flow is exact) is
2e-5 relative (measured: 1.4e-5 to 9.6e-5 on this grid); 0.1 % leaves a margin of 10x over
that and stays 6x below the smallest rate change of the grid (K_F (K, 1.1 K): -0.59 % at
delta = 0.1), so a prediction that ignored the mismatch -- or the first-order (quasi-steady)
one for an asymmetric K_F, more than 10 % off -- fails it (checked below).
"""

import math

import numpy as np
import pytest

from tiltalloc.alloc import simulate
from tiltalloc.analysis.drift import drift_rate
from tiltalloc.analysis.mismatch_drift import mismatch_drift

K = 0.001
TOL = 1e-3
DELTA = 0.1  # the split at which the rates are compared (crossed by every run below)
GRID = [{"plant.mass": 0.9}, {"plant.mass": 1.1},
        {"plant.k_f": [0.9 * K, 0.9 * K]}, {"plant.k_f": [1.1 * K, 1.1 * K]},
        {"plant.k_f": [1.1 * K, K]}, {"plant.k_f": [K, 1.1 * K]},
        {"plant.mass": 1.1, "plant.k_f": [0.9 * K, 0.9 * K]}]


def _sim_rate_at(overrides, delta=DELTA):
    """The simulated split's rate where it crosses ``delta``: a quadratic fit over 20 s
    around the crossing (as analysis.metrics fits split_rate over a window)."""
    res = simulate("fl3", "pinv", duration=800.0, every=10, overrides=overrides)
    t, s = res.t, res["split"]
    late = t > 50.0  # after the start's transient
    i = int(np.argmax(late & (s >= delta)))
    assert s[i] >= delta and t[i] > 60.0 and t[i] < 780.0, "the run does not cross delta"
    win = np.abs(t - t[i]) <= 10.0
    c = np.polyfit(t[win] - t[i], s[win], 2)
    return float(c[1]), float(c[2])


@pytest.fixture(scope="module")
def matched():
    return _sim_rate_at({})


@pytest.mark.parametrize("ov", GRID, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
def test_pinv_rate_under_mismatch_agrees_with_simulation(ov, matched):
    sim, d = _sim_rate_at(ov)
    sim0, d0 = matched
    m = mismatch_drift("fl3", "pinv", ov, delta=d, n_curve=0)
    assert m.applicable and not m.holds
    assert m.rate == pytest.approx(sim, rel=TOL)
    # matched: the exact flow of drift_rate at the same split
    assert m.rate_matched == pytest.approx(float(drift_rate("fl3", "pinv", d)), rel=1e-9)
    # the sign of the change, against the matched simulation at the same split
    sim_change = sim / (sim0 + (d - d0) * _slope()) - 1.0
    assert abs(sim_change) > 2e-3
    assert np.sign(m.rate_ratio - 1.0) == np.sign(sim_change)
    assert m.change == ("faster" if sim_change > 0 else "slower")
    # the test can fail: ignoring the mismatch is off by more than the tolerance
    assert abs(m.rate_matched / sim - 1.0) > TOL
    if not m.exact:  # ... and so is the first-order (quasi-steady) manifold
        assert abs(m.rate_first_order / sim - 1.0) > TOL


def _slope():
    h = 1e-4
    return float(drift_rate("fl3", "pinv", DELTA + h) - drift_rate("fl3", "pinv", DELTA - h)) / (
        2 * h)


def test_scalar_mass_mismatch_is_the_null_vector_formula_at_the_controllers_level():
    """An independent route for plant.mass: the loop p'' = c b, b' = nu (c = m/m_p) tracks
    the circle with the gain H(i Omega) = c d(s) / (s^3 + k1 s^2 + c (k2 s + k3)); the
    controller's model acceleration is |H| a_c / c, and pinv's rate is the null-space formula
    of the family at that level."""
    from tiltalloc.alloc import load_scenario

    sc = load_scenario("fl3")
    v, ref = sc.vehicle, sc.reference
    mp = 1.1
    c = v.mass / mp
    s = 1j * ref.omega
    k1, k2, k3 = sc.get("controller.gains")
    H = c * (s ** 3 + k1 * s ** 2 + k2 * s + k3) / (s ** 3 + k1 * s ** 2 + c * (k2 * s + k3))
    level = abs(H) / c  # the model's acceleration over a_c
    # the family at that level is the matched family of a reference with a_c * level:
    # the same circle with speed scaled by sqrt(level)
    speed = float(sc.get("reference.speed")) * math.sqrt(level)
    radius = float(sc.get("reference.radius")) * level ** 0  # keep R: a_c = V^2 / R
    expect = drift_rate("fl3", "pinv", 0.05, overrides={"reference.speed": speed,
                                                         "reference.radius": radius})
    # that reference turns at Omega' = V'/R: pinv's rate is Omega n3^2/|n|^2, scale back
    expect *= ref.omega / (speed / radius)
    m = mismatch_drift("fl3", "pinv", {"plant.mass": mp}, delta=0.05, n_curve=0)
    assert m.exact
    assert m.rate == pytest.approx(expect, rel=1e-6)


# the fl3 thrust-coefficient and tilt cases find their equilibrium slowly (25-120 s each)
_SLOW = pytest.mark.slow


@pytest.mark.parametrize("scenario,ov", [
    ("fl3", {"plant.mass": 1.1}),
    pytest.param("fl3", {"plant.k_f": [1.1 * K, K]}, marks=_SLOW),
    pytest.param("fl3", {"plant.k_f": [K, 0.5 * K]}, marks=_SLOW),
    pytest.param("fl3", {"plant.theta": 0.6}, marks=_SLOW),
    ("fl4", {"plant.mass": 0.9}), ("fl4", {"plant.k_f": [K, 1.1 * K]})],
    ids=lambda o: o if isinstance(o, str) else ",".join(f"{k}={v}" for k, v in o.items()))
def test_nullspace_holds_where_predicted(scenario, ov):
    m = mismatch_drift(scenario, "nullspace", ov, n_curve=0)
    assert m.holds and m.equilibrium["stable"]
    res = simulate(scenario, "nullspace", duration=120.0, every=10, overrides=ov)
    t, s = res.t, res["split"]
    win = t > 100.0
    assert res.status.name.lower() == "ok"
    assert abs(np.polyfit(t[win], s[win], 1)[0]) < 1e-7  # held
    assert s[-1] == pytest.approx(m.equilibrium["split"], abs=1e-7)
    # where: with the mismatch the held split is not the matched one (0), and the test
    # would catch a prediction of 0
    assert abs(m.equilibrium["split"]) > 1e-5
    assert np.hypot(*(res["x"][-1] - res["x_ref"][-1], res["y"][-1] - res["y_ref"][-1])) \
        == pytest.approx(m.equilibrium["position_error"], rel=1e-4)


@pytest.mark.parametrize("allocator", ["pinv", "nullspace"])
def test_an_inertia_mismatch_holds_nothing(allocator):
    ov = {"plant.inertia_top": 0.0011}
    m = mismatch_drift("fl3", allocator, ov)
    assert not m.applicable and not m.holds
    assert "inertia ratio" in m.reason
    res = simulate("fl3", allocator, duration=100.0, every=100, overrides=ov)
    assert res.status.name.lower() != "ok" or res["err"][-1] > 1e3  # tracking is lost


def test_pinv_does_not_hold_and_the_simulation_drifts():
    ov = {"plant.mass": 1.1}
    m = mismatch_drift("fl3", "pinv", ov)
    assert not m.holds and m.equilibrium is None
    sim, _ = _sim_rate_at(ov)
    assert sim > 1e-4


def test_fl4_gives_no_rate_but_a_verdict_and_the_cli_prints_it(capsys):
    m = mismatch_drift("fl4", "pinv", {"plant.mass": 1.1})
    assert not math.isfinite(m.rate) and "not derived" in m.rate_note and not m.holds
    from tiltalloc.analysis.cli import _mismatch_lines

    lines = _mismatch_lines(m)
    assert len(lines) == 2 and "plant.mass=1.1" in lines[0]
    lines = _mismatch_lines(mismatch_drift("fl3", "pinv", {"plant.mass": 1.1}))
    assert "slower than matched" in lines[0] and "does not hold" in lines[1]


def test_matched_loop_reduces_to_the_drift_rate_and_json():
    import json

    m = mismatch_drift("fl3", "pinv", None, delta=0.2)
    assert m.mismatch == {} and m.rate_ratio == pytest.approx(1.0, abs=1e-12)
    assert m.rate == pytest.approx(float(drift_rate("fl3", "pinv", 0.2)), rel=1e-9)
    json.dumps(m.to_dict(), allow_nan=False)


def test_mismatch_study_has_the_prediction_beside_the_simulation():
    """The report's mismatch study (quick: 30 s runs, the rate fitted over the last 3 s, so
    a looser 0.5 %: the slowest error mode of the K_F x 0.8 cells has not quite died out)."""
    from tiltalloc.analysis.studies import mismatch_study

    st = mismatch_study(quick=True, scheduler="inprocess")
    p = st.data["pinv"]
    sim, pred = np.array(p["split_rate"]), np.array(p["predicted_rate"])
    assert np.all(np.isfinite(pred)) and np.ptp(sim) > 0.2 * np.mean(sim)
    assert np.allclose(pred, sim, rtol=5e-3, atol=0.0)
    n = st.data["nullspace"]
    assert np.all(n["predicted_holds"]) and np.all(np.abs(n["split_rate"]) < 1e-6)
    assert "predicted from the slow manifold" in st.finding


@pytest.mark.slow
def test_drift_analysis_under_mismatch_integrates_the_mismatched_slow_flow():
    """analyze's drift table under plant.k_f = (1.1 K, K): the slow flow of the mismatched
    loop's invariant manifold predicts omega^2 to 0.5 % over 2000 s, where the model's own
    family at the simulated split is off by more (the plant flies another level)."""
    from tiltalloc.alloc import load_scenario
    from tiltalloc.analysis.drift import Family, drift_analysis

    sc = load_scenario("fl3").with_overrides({"plant.k_f": [1.1 * K, K]})
    dr = drift_analysis(sc, "pinv", t_start=100.0, t_end=2000.0)
    assert dr.mismatch_flow == "mismatch"
    assert dr.max_rel_error < 5e-3
    assert dr.simulated["q2"][-1] < 0.5 * dr.simulated["q2"][0]  # it has drifted far
    fam = Family.of(sc)
    i = dr.times.index(1000.0)
    q_model = fam.q(dr.simulated["delta"][i])
    assert abs(q_model[0] / dr.simulated["q1"][i] - 1.0) > 5e-3  # ignoring it would fail
