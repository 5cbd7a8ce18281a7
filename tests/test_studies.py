"""The sweep studies: their numbers re-derived from single runs, their findings from data."""

import json
import math

import numpy as np
import pytest

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis import studies as T

# the module-scoped fixture `gait` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_studies")


def _ise(res) -> float:
    # Simpson's rule on the recorded rows: a different quadrature than the metric's
    from scipy.integrate import simpson

    return float(simpson(res["err"] ** 2, x=res["t"]))


def test_ise_against_a_closed_form():
    class R:
        def __init__(self, t):
            self.d = {"t": t, "err": np.exp(-t)}

        def __getitem__(self, k):
            return self.d[k]

    t = np.linspace(0.0, 3.0, 30001)
    assert M.integral_squared_error(R(t)) == pytest.approx((1 - math.exp(-6.0)) / 2, rel=1e-8)


@pytest.fixture(scope="module")
def gait():
    return T.gait_nnls_vs_clipping(quick=True, scheduler="inprocess")


def test_gait_study_numbers(gait):
    d = gait.data
    n = d["n_starts"]
    assert n == 60 and len(d["ratio"]) == n
    off = np.array(d["position_offset"])
    vel = np.array(d["velocity_offset"])
    assert np.all(np.abs(off) <= 5.0) and np.all(np.abs(vel) <= 5.0)
    assert off.std() > 1.0  # really spread over the box
    sc = load_scenario("gait").with_overrides({"plant.saturation": "clip"})
    for k in (0, 17, 59):  # a few starts flown again, one simulate call each
        ov = {"initial.position": off[k].tolist(), "initial.velocity": vel[k].tolist()}
        rp = simulate(sc.with_overrides(ov), "pinv", duration=10.0)
        rq = simulate(sc.with_overrides(ov), "qp", duration=10.0)
        assert d["ise_pinv"][k] == pytest.approx(_ise(rp), rel=1e-3)
        assert d["ise_qp"][k] == pytest.approx(_ise(rq), rel=1e-3)
        if math.isfinite(d["ratio"][k]):
            assert d["ratio"][k] == pytest.approx(_ise(rq) / _ise(rp), rel=2e-3)
    for name in ("pinv", "qp"):
        v = np.array(d[f"verdict_{name}"])
        assert d["diverge_fraction"][name] == pytest.approx(np.mean(v == "diverges"))
    r = np.array(d["ratio"], dtype=float)
    fin = r[np.isfinite(r)]
    assert d["both_converge"] == fin.size
    assert d["ratio_quantiles"]["50%"] == pytest.approx(np.median(fin))
    assert d["qp_lower_fraction"] == pytest.approx(np.mean(fin < 1))
    # the paper's start, flown independently
    p = d["paper_start"]
    rp, rq = simulate(sc, "pinv", duration=10.0), simulate(sc, "qp", duration=10.0)
    assert p["ratio"] == pytest.approx(_ise(rq) / _ise(rp), rel=2e-3)
    # the finding quotes these numbers
    f = gait.finding
    assert f"{n} random starts" in f and f"{d['ratio_quantiles']['50%']:.2f}" in f
    assert f"{p['ratio']:.2f}" in f and f"{d['diverge_fraction']['pinv']:.1%}" in f
    json.dumps(gait.to_dict(), allow_nan=False)
    gait.plot()


def test_drift_study_against_theory():
    st = T.drift_vs_tilt_weight(quick=True, scheduler="inprocess")
    d = st.data
    w = np.array(d["tilt_weight"])
    rate = np.array(d["split_rate"])
    inside = np.array(d["interior"])
    assert rate.shape == (2, w.size) and inside[:, 0].all()
    # drift theory (independent of the simulation) at the start of the family: f grows
    # with the tilt weight, so the split moves further in the same time
    from tiltalloc.analysis.drift import drift_rate

    f0 = [float(drift_rate("fl3", "wpinv", 0.0, overrides={"allocator.weights": [1, 1, x]}))
          for x in w]
    assert np.all(np.diff(np.abs(f0)) > 0)
    split = np.abs(np.array(d["final_split"]))
    assert np.all(np.diff(split[0]) >= -1e-9)
    assert np.all(split <= d["theta"] + 1e-6)
    th = np.array(d["theory_rate"])
    ok = inside & (np.abs(rate) > 1e-12)
    assert np.all(np.abs(th[ok] - rate[ok]) <= 0.25 * np.abs(rate[ok]))
    assert "grows" in st.finding
    st.plot()


def test_mismatch_study_runs():
    st = T.mismatch_study(quick=True, scheduler="inprocess")
    d = st.data
    for name in ("pinv", "nullspace"):
        fe = np.array(d[name]["final_error"])
        assert fe.shape == (3, 3)
        assert set(np.ravel(d[name]["verdict"])) <= set(M.VERDICTS)
    # the matched cell equals a plain run
    res = simulate("fl3", "nullspace", duration=30.0)
    assert d["nullspace"]["final_error"][1][1] == pytest.approx(res["err"][-1], rel=1e-9)
    st.plot()


def test_convergence_region():
    W = np.array([[100.0, 0.0], [0.0, 64.0]])
    st = T.convergence_region(quick=True, ellipse=W, scheduler="inprocess")
    d = st.data
    fe = np.array(d["final_error"])
    conv = np.array(d["converged"])
    assert fe.shape == conv.shape == (9, 9)
    assert np.array_equal(conv, (fe < 1e-2) & (np.array(d["verdict"]) != "diverges"))
    x = np.array(d["x"])
    c = int(np.argmin(np.abs(x)))
    assert conv[c, c]  # the paper's start converges
    # one grid point flown again
    i, j = 0, 8
    res = simulate("gait", "pinv", duration=20.0,
                   overrides={"initial.position": [float(x[i]), float(x[j])]})
    assert fe[i, j] == pytest.approx(res["err"][-1], rel=1e-9)
    r = d["inner_square"]
    inside = (np.abs(x)[:, None] <= r) & (np.abs(x)[None, :] <= r)
    assert conv[inside].all()
    # the square's claim says it rests on the grid points inside it, counted here again
    assert d["inner_square_points"] == int(inside.sum())
    assert (f"the {int(inside.sum())} grid points with |dx|, |dy| <= {r:g} m all do (grid "
            "points only" in st.finding), st.finding
    assert "every offset" not in st.finding
    st.plot()


def test_convergence_region_draws_the_certified_region_of_the_loop_that_ran():
    st = T.convergence_region(quick=True, ellipse="certificate", scheduler="inprocess")
    d = st.data
    lev = d["certified"]
    assert lev is not None, st.finding
    value = np.array(lev["value"])
    conv = np.array(d["converged"])
    inside = value <= 1.0
    assert inside.sum() >= 3  # the region covers some of the grid, not a point
    assert conv[inside].all()  # a certified start that diverged would refute the region
    # the level is x' W^-1 x of the rotating-frame error of the start, recomputed here
    # from the start's world state: position error rotated by -beta(0), velocity error
    from tiltalloc.analysis.frames import Family
    from tiltalloc.analysis.roa import roa_ellipsoid
    from tiltalloc.analysis.satmodel import saturated_model

    sc = load_scenario("gait")
    Winv = np.linalg.inv(np.asarray(roa_ellipsoid(saturated_model(sc)[0])["W"]))
    fam = Family.of(sc)
    b = fam.beta(0.0)[0]
    R = np.array([[math.cos(b), math.sin(b)], [-math.sin(b), math.cos(b)]])
    ref = sc.reference.evaluate(0.0)
    x = np.array(d["x"])
    i, j = 2, 6
    e = np.concatenate([R @ (np.array([x[i], x[j]]) - ref[0]),
                        R @ (np.asarray(sc.initial_state()[2:4]) - ref[1])])
    assert value[i][j] == pytest.approx(float(e @ Winv @ e), rel=1e-9)
    assert "certified region" in st.finding
    st.plot()


def test_convergence_region_says_when_no_certified_region_exists():
    st = T.convergence_region("fl3", "nullspace", quick=True, extent=2.0,
                              ellipse="certificate", scheduler="inprocess")
    assert st.data["certified"] is None
    assert "is not drawn" in st.finding
