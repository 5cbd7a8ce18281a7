"""Every allocation method in the loops it applies to, and what each must achieve (issue 3)."""

import numpy as np
import pytest

from tiltalloc.alloc import AllocationProblem, ConfigError, UnknownAllocatorError, simulate
from tiltalloc.alloc.allocators import (
    AT_BOUND,
    FALLBACK,
    NONFINITE,
    OK,
    SINGULAR,
    available_allocators,
    make_allocator,
)

COMPILED = ["pinv", "wpinv", "nullspace", "gait", "rpi", "qp"]


@pytest.mark.parametrize("scenario", ["fl3", "gait", "fl4"])
@pytest.mark.parametrize("name", COMPILED)
def test_every_method_runs_in_every_loop_it_applies_to(scenario, name):
    alloc = make_allocator(name)
    if scenario not in alloc.loops:
        with pytest.raises(ConfigError, match="does not apply"):
            simulate(scenario, name, duration=1.0)
        return
    res = simulate(scenario, name, duration=3.0)
    assert res.ok and np.all(np.isfinite(res.data))


def _late(res, t0=100.0):
    return res["t"] >= t0


def _ratio(res):
    q1, q2 = res.q1[-1], res.q2[-1]
    return abs(q1 - q2) / (q1 + q2)


@pytest.mark.parametrize("name", ["nullspace", "gait"])
def test_split_holding_methods_remove_the_drift(name):
    pinv = simulate("fl3", "pinv", duration=2000.0, every=100)
    res = simulate("fl3", name, duration=2000.0, every=100)
    assert _ratio(pinv) > 0.8
    assert _ratio(res) < 0.02
    assert res["err"][_late(res)].max() < 1e-5  # tracking unchanged


def test_qp_keeps_omega_above_its_minimum_and_stops_the_drift_there():
    lim = 20.0
    res = simulate("fl3", "qp", duration=2000.0, every=10, overrides={"limits.omega_min": lim})
    w = np.minimum(res["omega1"], res["omega2"])
    assert w.min() >= lim * (1 - 1e-6)
    assert res["err"][_late(res)].max() < 1e-3
    # run on until the drift reaches the bound: qp holds it there, pinv pushes through
    qp = simulate("fl3", "qp", duration=6000.0, every=100, overrides={"limits.omega_min": lim})
    pinv = simulate("fl3", "pinv", duration=6000.0, every=100, overrides={"limits.omega_min": lim})
    assert np.minimum(pinv["omega1"], pinv["omega2"]).min() < 0.5 * lim
    wq = np.minimum(qp["omega1"], qp["omega2"])
    assert wq.min() >= lim * (1 - 1e-6)
    assert wq[-1] == pytest.approx(lim, rel=1e-6)  # the drift ended at the limit
    assert qp["err"][_late(qp)].max() < 1e-3
    assert qp.counters["at_bound"] > 0


def test_fl4_qp_removes_the_clip_divergence():
    pinv = simulate("fl4", "pinv", duration=4000.0, every=100)
    qp = simulate("fl4", "qp", duration=4000.0, every=100)
    assert pinv.scenario.get("plant.saturation") == "clip"
    assert pinv["err"][-1] > 1.0
    assert qp["err"][_late(qp, 50.0)].max() < 1e-2
    assert min(qp["omega1"].min(), qp["omega2"].min()) >= -1e-9


def test_gait_loop_nnls_respects_the_bound_and_tracks():
    clip = simulate("gait", "pinv", duration=10.0)
    nnls = simulate("gait", "qp", duration=10.0)
    assert np.all(nnls["q1_cmd"] >= 0) and np.all(nnls["q2_cmd"] >= 0)
    assert np.any(clip["q1_cmd"] < 0) or np.any(clip["q2_cmd"] < 0)
    assert nnls["err"][-1] < 0.05 and _ratio(nnls) < 0.01


def _problem(B, nu, lo, hi, up=None):
    B = np.asarray(B, float)
    n = B.shape[1]
    return AllocationProblem(B, np.asarray(nu, float), np.asarray(lo, float),
                             np.asarray(hi, float), np.zeros(n) if up is None else up)


@pytest.mark.parametrize("name", COMPILED)
def test_degenerate_problems_never_yield_nan(name):
    alloc = make_allocator(name)
    B = np.array([[0.3, 0.2, -4.0], [0.1, 0.4, 2.0]])
    cases = {
        "lo>hi": _problem(B, [1.0, 2.0], [0, 0, 1], [1, 1, -1]),
        "rank-deficient": _problem([[1, 2, 3], [2, 4, 6.0]], [1.0, 1.0], [-9] * 3, [9] * 3),
        "zero B": _problem(np.zeros((2, 3)), [1.0, 1.0], [-1] * 3, [1] * 3),
        "nan nu": _problem(B, [np.nan, 1.0], [-1] * 3, [1] * 3),
    }
    for what, prob in cases.items():
        res = alloc.allocate(prob)
        assert np.all(np.isfinite(res.u)), (name, what, res)
        assert res.status in (OK, AT_BOUND, FALLBACK, SINGULAR, NONFINITE)
        if what == "nan nu":
            assert res.status == NONFINITE
    if name in ("qp", "rpi"):
        assert alloc.allocate(cases["lo>hi"]).status == FALLBACK
        assert alloc.allocate(cases["rank-deficient"]).status in (OK, AT_BOUND)
    if name == "pinv":
        assert alloc.allocate(cases["zero B"]).status == SINGULAR


def test_qp_solves_a_bounded_problem_by_hand():
    # B u = nu with u <= 0.5 on the first input: the analytic optimum of a 2 x 2 case
    qp = make_allocator("qp", epsilon=1e-12)
    prob = _problem(np.eye(2), [1.0, 1.0], [-np.inf, -np.inf], [0.5, np.inf])
    res = qp.allocate(prob)
    np.testing.assert_allclose(res.u, [0.5, 1.0], atol=1e-9)
    assert res.status == AT_BOUND


def test_unknown_backend_names_the_available_ones():
    with pytest.raises(UnknownAllocatorError, match="available: .*pinv"):
        make_allocator("qp-notasolver")
    assert "qp" in available_allocators()
