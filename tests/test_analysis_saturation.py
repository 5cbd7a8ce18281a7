"""Saturation: circle criterion on textbook cases, describing function, verified ROA."""

import json
import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq
from shared_results import FL4_GAIT_SATURATION, fl4_gait_saturation

from tiltalloc.alloc.scenario import resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.analysis.frames import Family
from tiltalloc.analysis.frames import from_world as _from_world
from tiltalloc.analysis.frames import rotating_field as _rotating_field
from tiltalloc.analysis.frames import to_world as _to_world
from tiltalloc.analysis.saturation import (
    SaturatedModel,
    circle_criterion,
    describing_function_analysis,
    largest_sector,
    saturated_model,
    saturation_analysis,
)


def test_circle_criterion_textbook_second_order():
    # H = 1/(s+1)^2: Re H(jw) = (1 - w^2)/(1 + w^2)^2 has its minimum -1/8 at w = sqrt(3),
    # so the criterion for the sector [0, k] (Re H > -1/k) holds exactly for k < 8
    H = control.tf([1.0], [1.0, 2.0, 1.0])
    assert circle_criterion(H, 0.0, 7.9).holds
    bad = circle_criterion(H, 0.0, 8.1)
    assert not bad.holds
    assert bad.min_real == pytest.approx(1.0 - 8.1 / 8.0, abs=1e-6)
    assert bad.omega_at_min == pytest.approx(math.sqrt(3.0), rel=1e-3)


def test_circle_criterion_unstable_first_order():
    # H = 1/(s - 1): Z = (s - 1 + k2)/(s - 1 + k1) is SPR iff k1 > 1 (and k2 > k1)
    H = control.tf([1.0], [1.0, -1.0])
    assert circle_criterion(H, 1.5, 10.0).holds
    c = circle_criterion(H, 0.5, 10.0)
    assert not c.holds and not c.shifted_stable
    best = largest_sector(H, 10.0)
    assert best.k1 == pytest.approx(1.0, rel=2e-3)


def _unit_sat_df(A):
    """Analytic describing function of the unit saturation (any control textbook)."""
    return (2 / math.pi) * (math.asin(1 / A) + (1 / A) * math.sqrt(1 - 1 / A ** 2))


def test_describing_function_of_a_saturated_triple_integrator():
    # one FL3 axis with its virtual command saturated: L = (3 s^2 + 3 s + 1)/s^3 crosses the
    # real axis at w = 1/sqrt(3), L = -9; the saturation's N(A) = 1/9 there gives the cycle
    n = 3
    k = [3.0, 3.0, 1.0]
    A = np.eye(n, k=1)
    B = np.eye(n)[:, -1:]
    K = -np.array([k[::-1]])
    m = SaturatedModel(A, B, K, -np.ones(1), np.ones(1), np.ones(1), ("e", "de", "dde"),
                       ("x",), False, "test")
    (res,) = describing_function_analysis(m)
    assert res["predicted"] and len(res["limit_cycles"]) == 1
    lc = res["limit_cycles"][0]
    assert lc["frequency"] == pytest.approx(1 / math.sqrt(3), rel=1e-3)
    a_exp = brentq(lambda a: _unit_sat_df(a) - 1 / 9, 1.0001, 1e3)
    assert lc["amplitude"] == pytest.approx(a_exp, rel=1e-3)
    # the PD loop on a double integrator never reaches -180 degrees: no cycle
    m2 = SaturatedModel(np.eye(2, k=1), np.eye(2)[:, -1:], -np.array([[1.0, 2.0]]),
                        -np.ones(1), np.ones(1), np.ones(1), ("e", "de"), ("x",), False, "t")
    assert not describing_function_analysis(m2)[0]["predicted"]


def test_gait_model_is_the_loop():
    # the exact saturated model must reproduce the full nonlinear loop's vector field,
    # including states where a propeller is clipped
    sc = resolve_scenario("gait")
    fam, cl = Family.of(sc), ClosedLoop(sc)
    model, _ = saturated_model(sc)
    assert model.exact
    rng = np.random.default_rng(1)
    n_clipped = 0
    for _ in range(50):
        x = rng.normal(scale=[8, 8, 8, 8])
        t = rng.uniform(0, 10)
        y = _from_world(sc.loop, fam, _to_world(sc.loop, fam, x, t), t)
        v = model.K @ y
        w = np.clip(v, model.lower, model.upper)
        n_clipped += int(np.any(w != v))
        dx_model = model.A @ y + model.B @ w
        dx_loop = _rotating_field(cl, fam, y, t)
        assert np.allclose(dx_model, dx_loop, rtol=1e-9, atol=1e-9)
    assert n_clipped > 5


@pytest.mark.slow  # a sampled certificate and its verification: about 20 s under load
def test_gait_roa_certificate_and_its_verification():
    sa = saturation_analysis("gait", None, n_samples=200, seed=0)
    assert sa.applicable and sa.exact
    e = sa.ellipsoid
    assert e["status"] == "optimal"
    assert e["lmi1_max_eig"] < 0 and e["lmi2_min_eig"] > -1e-7
    # the certificate directly: V = x' W^-1 x decreases on the boundary, in the real loop
    sc = resolve_scenario("gait")
    fam, cl = Family.of(sc), ClosedLoop(sc)
    P = np.linalg.inv(e["W"])
    Lc = np.linalg.cholesky(e["W"])
    rng = np.random.default_rng(2)
    for _ in range(200):
        z = rng.standard_normal(4)
        x = Lc @ (z / np.linalg.norm(z))
        assert x @ P @ _rotating_field(cl, fam, x, 0.0) < 0
    # every sampled initial error inside converges in the full nonlinear loop
    assert sa.n_samples == 200
    assert sa.verified_fraction == 1.0
    o = sa.outside_scale
    assert o["min"] >= 1.0 and o["median"] >= o["min"]
    # and the check is not vacuous: far enough outside, the clipped loop is lost
    assert o["n_diverged"] > 0 and o["diverged_min"] >= 1.0
    json.dumps(sa.to_dict(), allow_nan=False)
    import matplotlib.figure

    assert isinstance(sa.plot(), matplotlib.figure.Figure)


def test_gait_circle_criterion_per_channel():
    # whatever sector the criterion certifies, every constant gain in it is a special case:
    # the loop closed with that gain on channel i (the other linear) must be stable
    model, _ = saturated_model("gait")
    for i in range(2):
        best = largest_sector(model.channel_loop(i), 1.0)
        assert best is not None and best.holds
        for k in np.linspace(best.k1, 1.0, 7):
            A = model.A_cl + (k - 1.0) * np.outer(model.B[:, i], model.K[i])
            assert np.all(np.linalg.eigvals(A).real < 0)
        if best.k1 > 0:  # and just below the certified sector the criterion must fail
            assert not circle_criterion(model.channel_loop(i), 0.9 * best.k1, 1.0).holds


def test_pinv_has_no_input_saturation_but_a_state_limit():
    sa = saturation_analysis("fl3", "pinv", n_samples=50, seed=0, n_directions=4)
    assert sa.applicable and not sa.exact
    assert sa.describing_function == [] and sa.circle == []
    assert sa.verified_fraction == 1.0
    # the acceleration error inside the ellipsoid stays within the thrust cone's disc
    W = sa.ellipsoid["W"]
    assert np.max(np.linalg.eigvalsh(W[4:6, 4:6])) <= (10 * math.sin(math.pi / 6)) ** 2 * 1.001


def test_fl3_qp_saturation():
    sa = saturation_analysis("fl3", "qp", n_samples=200, seed=0, n_directions=6)
    assert sa.applicable and sa.ellipsoid["status"] == "optimal"
    # a saturated triple integrator: the describing function predicts the (unstable) cycle
    for d in sa.describing_function:
        assert d["predicted"]
        assert d["limit_cycles"][0]["frequency"] == pytest.approx(1 / math.sqrt(3), rel=1e-3)
    assert sa.n_samples == 200
    assert sa.verified_fraction == 1.0


@pytest.mark.slow  # 180 sampled starts, and the certificate of fl4 + gait (shared)
@pytest.mark.xdist_group(FL4_GAIT_SATURATION)
def test_fl4_certificate_needs_the_split_held():
    """The FL4 model assumes the split holds during the transient.

    With ``gait`` (tilt scheduled) and ``qp`` (a bound stops the propeller at zero) that is
    so and every sampled start converges; ``pinv`` conserves the split rate a transient
    gives it (a double zero eigenvalue, see the linear analysis), so a propeller soon
    crosses zero under the clip and the loop is lost: most starts diverge.
    """
    # gait's is the analysis whose certificate test_analysis_certificates.py checks
    sa = fl4_gait_saturation()
    assert sa.n_samples == 60 and sa.verified_fraction == 1.0
    sa = saturation_analysis("fl4", "qp", n_samples=60, seed=0, n_directions=2)
    assert sa.verified_fraction == 1.0
    sa = saturation_analysis("fl4", "pinv", n_samples=60, seed=0, n_directions=2)
    assert sa.verified_fraction < 0.5
