"""State drift theory against geometry and against the full nonlinear simulation."""

import json
import math

import numpy as np
import pytest

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.analysis.drift import Family, drift_analysis, drift_rate

SC = load_scenario("fl3")
V = SC.vehicle
REF = SC.reference
W = REF.omega
A_C = REF.radius * W ** 2


def _null_vector(delta):
    """Null vector of the FL3 effectiveness on the family, from the vehicle geometry alone.

    In the disc frame the speed columns are 2 w_i (K/m) (cos theta, +-sin theta) and the tilt
    column (1 - r) perp(a) with a = a_c (cos delta, sin delta).
    """
    th, k = V.theta, V.k_f / V.mass
    s = V.mass * A_C / V.k_f
    q1 = 0.5 * s * (math.cos(delta) / math.cos(th) + math.sin(delta) / math.sin(th))
    q2 = 0.5 * s * (math.cos(delta) / math.cos(th) - math.sin(delta) / math.sin(th))
    w1, w2 = math.sqrt(q1), math.sqrt(q2)
    B = np.array([[2 * w1 * k * math.cos(th), 2 * w2 * k * math.cos(th),
                   -(1 - V.r) * A_C * math.sin(delta)],
                  [2 * w1 * k * math.sin(th), -2 * w2 * k * math.sin(th),
                   (1 - V.r) * A_C * math.cos(delta)]])
    return np.cross(B[0], B[1])


def test_family_produces_the_centripetal_acceleration():
    fam = Family.of(SC)
    for delta in (-0.4, 0.0, 0.2, 0.5):
        for t in (0.0, 1.3, 40.0):
            q = fam.q(delta)
            phi = W * t - delta  # delta = beta - phi
            a = V.acceleration(phi, q)
            a_ref = REF.evaluate(t)[2]
            assert np.allclose(a, a_ref, atol=1e-10)
    q = fam.q(V.theta)
    assert abs(q[1]) < 1e-9 * q[0]  # delta = theta: one thrust alone


def test_split_column_is_the_angle_from_mid_line_to_centre():
    res = simulate("fl3", "pinv", duration=120.0, every=100)
    i = np.searchsorted(res.t, 100.0)
    beta = W * res.t[i]
    phi = (1 - V.r) * res["alpha"][i]
    wrapped = math.atan2(math.sin(beta - phi), math.cos(beta - phi))
    assert res["split"][i] == pytest.approx(wrapped, abs=1e-6)


def test_pinv_flow_is_the_null_space_formula():
    deltas = np.linspace(-0.45, 0.45, 7)
    f = drift_rate("fl3", "pinv", deltas)
    for d, fi in zip(deltas, f, strict=True):
        n = _null_vector(d)
        assert fi == pytest.approx(W * n[2] ** 2 / (n @ n), rel=1e-8)
    assert np.all(f > 0)  # pinv never holds the split


@pytest.mark.parametrize("w3", [0.3, 3.0])
def test_wpinv_flow_scales_with_the_tilt_weight(w3):
    d = 0.2
    f = drift_rate("fl3", "wpinv", d, overrides={"allocator.weights": [1.0, 1.0, w3]})
    n = _null_vector(d)
    expect = W * w3 ** 2 * n[2] ** 2 / (n[0] ** 2 + n[1] ** 2 + w3 ** 2 * n[2] ** 2)
    assert f == pytest.approx(expect, rel=1e-8)


def test_fl3_pinv_prediction_matches_simulation_to_half_a_percent():
    dr = drift_analysis("fl3", "pinv", t_start=100.0, t_end=2000.0)
    assert dr.times[0] == 100.0 and dr.times[-1] == 2000.0 and len(dr.times) >= 5
    assert all(v is not None for v in dr.rel_error["q1"] + dr.rel_error["q2"])
    assert dr.max_rel_error < 5e-3
    assert dr.drifts
    # the split has moved far: the check is not passed by a prediction that stays put
    assert dr.simulated["q1"][-1] > 1.5 * dr.simulated["q2"][0]
    assert dr.end_state["kind"] == "one thrust alone"
    assert dr.end_state["delta"] == pytest.approx(V.theta)
    assert dr.end_state["q2"] == pytest.approx(0.0, abs=1e-6)
    json.dumps(dr.to_dict(), allow_nan=False)


@pytest.mark.parametrize("allocator", ["nullspace", "gait"])
def test_split_holding_allocators_predict_no_drift(allocator):
    dr = drift_analysis("fl3", allocator, t_start=100.0, t_end=2000.0)
    assert not dr.drifts
    q_ss = V.mass * A_C / (2 * V.k_f * math.cos(V.theta))
    for key in ("q1", "q2"):
        assert dr.predicted[key][-1] == pytest.approx(q_ss, rel=1e-6)
        assert dr.simulated[key][-1] == pytest.approx(q_ss, rel=1e-5)
    eq = dr.rate_curve["equilibria"]
    assert any(abs(e["delta"]) < 1e-9 and e["stable"] for e in eq)
    assert dr.end_state["kind"] == "equilibrium"


def test_gait_loop_has_no_family():
    dr = drift_analysis("gait", None, t_start=100.0, t_end=500.0)
    q_ss = V.mass * A_C / (2 * V.k_f * math.cos(V.theta))
    assert not dr.drifts
    assert dr.simulated["q1"][-1] == pytest.approx(q_ss, rel=1e-5)
    assert dr.simulated["q2"][-1] == pytest.approx(q_ss, rel=1e-5)


def test_qp_drift_ends_on_its_speed_bound():
    wmin = 30.0
    sc = SC.with_overrides({"limits.omega_min": wmin})
    dr = drift_analysis(sc, "qp", t_start=100.0, t_end=2000.0)
    assert dr.end_state["kind"] == "at a bound"
    assert dr.end_state["q2"] == pytest.approx(wmin ** 2, rel=1e-4)
    assert dr.simulated["q2"][-1] == pytest.approx(wmin ** 2, rel=1e-4)
    assert dr.max_rel_error < 5e-3


def test_fl4_second_order_drift_and_time_of_thrust_loss():
    res = simulate("fl4", "pinv", duration=600.0, every=10)
    t_limit = res.counters["first_limit_time"]
    dr = drift_analysis("fl4", "pinv", t_start=100.0, t_end=600.0)
    assert dr.order == 2
    i = dr.times.index(200.0)
    for key in ("q1", "q2"):
        assert dr.rel_error[key][i] < 5e-3
    # the reduced flow predicts when the second thrust runs out
    assert dr.end_state["kind"] == "one thrust alone"
    assert dr.end_state["time"] == pytest.approx(t_limit, abs=2.0)


def test_plot_returns_a_figure():
    import matplotlib.figure

    dr = drift_analysis("fl3", "pinv", t_start=100.0, t_end=300.0)
    assert isinstance(dr.plot(), matplotlib.figure.Figure)


def test_a_stiff_slow_flow_goes_to_an_implicit_method_and_stays_exact():
    """Issue 25, newcomer run: on the ellipse with motor lag the slow flow is stiff and
    DOP853 took 75 649 steps (1.13 M evaluations) without reaching t_end in 197 s of CPU.
    Past its budget Radau takes over.  Reference: y' = -k (y - 1) has y = 1 + (y0 - 1)
    e^(-k t); DOP853 alone would need about 3.3 k / t_end steps of 12 evaluations."""
    import math

    from tiltalloc.analysis import drift as D

    k, calls = 1e4, [0]

    def rhs(t, y):
        calls[0] += 1
        return [-k * (y[0] - 1.0)]

    def edge(t, y):
        return abs(y[0]) - 10.0

    edge.terminal = True
    sol = D._integrate_slow_flow(rhs, (0.0, 100.0), [0.5], edge)
    assert sol.success and sol.t[-1] == 100.0
    assert calls[0] < 2 * D.STIFF_EVALUATIONS  # not the millions DOP853 would take
    for t in (1e-4, 5e-4, 1.0, 100.0):
        assert math.isclose(sol.sol(t)[0], 1.0 - 0.5 * math.exp(-k * t), rel_tol=1e-6,
                            abs_tol=1e-9)
