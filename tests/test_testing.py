"""tiltalloc.testing's assertion helpers: they pass on good runs and fail with the numbers.

Every expected number in a message is recomputed here from the result's own arrays (or by
an independent run), never pasted from an earlier run.
"""

import dataclasses
import re

import numpy as np
import pytest

from tiltalloc.alloc import AllocationResult, Allocator, Status, simulate
from tiltalloc.analysis.linear import linear_analysis
from tiltalloc.analysis.saturation import saturation_analysis
from tiltalloc.testing import (
    LIMIT_OVERRIDES,
    assert_allocates_finite,
    assert_allocates_within_bounds,
    assert_certified,
    assert_converges_from,
    assert_holds_split,
    assert_no_nonfinite,
    assert_respects_limits,
    assert_tracks,
    degenerate_problems,
    load_spec,
    random_problems,
    random_starts,
)

# the module-scoped fixture `certified_gait` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_testing")


class NanAfter(Allocator):
    """pinv that returns NaN from t = 1 s on: the loop must stop there, not integrate NaN."""

    def allocate(self, p):
        u = p.B.T @ np.linalg.solve(p.B @ p.B.T, p.nu)
        return AllocationResult(u * (np.nan if p.t >= 1.0 else 1.0), Status.OK)


def _numbers(text):
    return [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


def test_assert_tracks_gives_the_largest_error_and_its_time():
    res = simulate("fl3", "pinv", duration=25.0)
    assert_tracks(res, tol=1e-3, after=20.0)
    win = res.t >= 20.0
    i = np.flatnonzero(win)[np.argmax(res["err"][win])]
    with pytest.raises(AssertionError) as exc:
        assert_tracks(res, tol=1e-9, after=20.0)
    msg = str(exc.value)
    assert f"position error {res['err'][i]:.3g} m at t = {res.t[i]:.4g} s" in msg
    assert "tol = 1e-09 m" in msg
    with pytest.raises(ValueError, match="beyond the end"):
        assert_tracks(res, after=30.0)


def test_a_stopped_run_fails_every_result_check_with_its_stop():
    res = simulate("fl3", NanAfter(), duration=5.0)
    assert res.status == "nonfinite"
    for check in (assert_tracks, assert_holds_split, assert_no_nonfinite):
        with pytest.raises(AssertionError, match=r"stopped at t = 1 s \(nonfinite\)"):
            check(res, **({} if check is assert_no_nonfinite else {"after": 0.0}))


def test_assert_respects_limits_names_the_limit_the_value_and_the_time():
    ov = LIMIT_OVERRIDES["fl3"]
    assert_respects_limits(simulate("fl3", "qp", duration=25.0, overrides=ov))
    res = simulate("fl3", "pinv", duration=25.0, overrides=ov)
    with pytest.raises(AssertionError) as exc:
        assert_respects_limits(res)
    msg = str(exc.value)
    w = res["omega1"]
    i = int(np.argmin(w))
    assert (f"omega1 (limits.omega_min): {w[i]:.6g} at t = {res.t[i]:.4g} s is below the "
            f"bound 40 by {40 - w[i]:.3g}") in msg
    a = res["dalpha"]
    k = int(np.argmax(np.abs(a)))
    assert f"alpha' (limits.tilt_rate): {a[k]:.6g} at t = {res.t[k]:.4g} s" in msg
    # the gait loop's bounds are on q = omega^2, both ends active here
    gait = simulate("gait", "pinv", duration=25.0, overrides=LIMIT_OVERRIDES["gait"])
    with pytest.raises(AssertionError, match=r"q2_cmd = omega2\^2 \(limits.omega_max\^2\)"):
        assert_respects_limits(gait)
    assert_respects_limits(simulate("gait", "qp", duration=25.0,
                                    overrides=LIMIT_OVERRIDES["gait"]))


def test_assert_holds_split_separates_the_drift_from_a_held_split():
    assert_holds_split(simulate("fl3", "nullspace", duration=25.0))
    res = simulate("fl3", "pinv", duration=25.0)
    win = res.t >= 20.0
    i = np.flatnonzero(win)[np.argmax(np.abs(res["split"][win]))]
    with pytest.raises(AssertionError) as exc:
        assert_holds_split(res, max_angle=1e-3, after=20.0)
    assert (f"split angle {res['split'][i]:+.3g} rad at t = {res.t[i]:.4g} s, |.| > "
            "max_angle = 0.001 rad") in str(exc.value)
    rate = np.polyfit(res.t[win], res["split"][win], 1)[0]
    assert f"split rate {rate:+.2e} rad/s" in str(exc.value)


def test_assert_no_nonfinite_passes_a_clean_run():
    assert_no_nonfinite(simulate("fl4", "pinv", duration=5.0))


def test_random_starts_lie_in_the_documented_neighbourhood():
    starts = random_starts("fl3", 200, seed=3, position=1.0, velocity=0.5)
    p = np.array([s["initial.position"] for s in starts])
    v = np.array([s["initial.velocity"] for s in starts])
    assert np.all(np.hypot(*p.T) <= 1.0) and np.all(np.hypot(*v.T) <= 0.5)
    assert np.hypot(*p.T).max() > 0.9 and np.hypot(*v.T).max() > 0.45  # the whole disc


def test_assert_converges_from_lists_the_starts_that_do_not_converge():
    recs = assert_converges_from("gait", "pinv", starts=3, seed=1)
    assert len(recs) == 3 and all(r["converged"] for r in recs)
    # far outside the neighbourhood FL3 + pinv loses some starts: a propeller stops
    with pytest.raises(AssertionError) as exc:
        assert_converges_from("fl3", "pinv", starts=10, seed=0, velocity=3.0)
    msg = str(exc.value)
    m = re.search(r"(\d+) of 10 random starts", msg)
    assert m and int(m.group(1)) >= 1
    line = re.search(r"dp = \(([-+.\d]+), ([-+.\d]+)\) m, dv = \(([-+.\d]+), ([-+.\d]+)\) m/s: "
                     r"error ([\d.e+]+) m", msg)
    assert line
    # that start, flown again by hand, does not track
    dpx, dpy, dvx, dvy = (float(line.group(k)) for k in range(1, 5))
    again = simulate("fl3", "pinv", duration=25.0,
                     overrides={"initial.position": [dpx, dpy], "initial.velocity": [dvx, dvy]})
    assert again["err"][again.t >= 20.0].max() > 1.0


@pytest.fixture(scope="module")
def certified_gait():
    return saturation_analysis("gait", "qp", n_samples=4, n_directions=1)


def test_assert_certified_on_a_saturation_analysis(certified_gait):
    sat = certified_gait
    assert sat.n_converged == sat.n_samples == 4
    assert_certified(sat)
    with pytest.raises(AssertionError, match="1 of 4 initial errors inside the certified"):
        assert_certified(dataclasses.replace(sat, n_converged=3))
    with pytest.raises(AssertionError, match="no saturation certificate: why not"):
        assert_certified(dataclasses.replace(sat, applicable=False, reason="why not"))
    no_w = dataclasses.replace(sat, ellipsoid={"status": "infeasible", "W": None})
    with pytest.raises(AssertionError, match="status 'infeasible'"):
        assert_certified(no_w)


def test_assert_certified_on_a_linear_analysis_and_on_analyze_output(certified_gait):
    lin = linear_analysis("fl3", "pinv")
    assert_certified(lin)
    assert_certified({"linear": lin, "saturation": certified_gait})
    bad = dataclasses.replace(lin, matched=np.append(lin.matched, 0.5 + 1j))
    with pytest.raises(AssertionError, match=r"linearised eigenvalue 0.5\+1j is not in the "
                                             "open left half-plane"):
        assert_certified(bad)
    with pytest.raises(TypeError):
        assert_certified({"drift": None})


def test_problem_checks_pass_the_built_ins_and_fail_with_the_problem():
    assert_allocates_within_bounds("qp", random_problems("fl3", 50, seed=5))
    assert_allocates_finite("pinv", degenerate_problems("fl3", "nonfinite-nu"),
                            nonfinite_input=True)
    with pytest.raises(AssertionError) as exc:
        assert_allocates_within_bounds("pinv", random_problems("gait", 50, seed=5))
    assert re.search(r"u\[\d\] = [-\d.e+]+ is (below lo|above hi) = [-\d.e+]+ by", str(exc.value))

    class Raw(Allocator):  # returns whatever it computes, NaN included
        def allocate(self, p):
            return AllocationResult(np.full(p.n, np.nan), Status.OK)

    with pytest.raises(AssertionError, match=r"u = \[nan, nan, nan\] is not finite"):
        assert_allocates_finite(Raw, degenerate_problems("fl3", "singular-B"))


def test_random_problems_are_well_posed_and_bind_their_bounds():
    probs = random_problems("fl3", 100, seed=7)
    for p in probs:
        assert np.linalg.cond(p.B @ p.B.T) <= 1e6
        assert np.all(p.lo <= p.u_pref) and np.all(p.u_pref <= p.hi)
    # a bound-free solution leaves the box in most of them: the bounds matter
    out = sum(bool(np.any((u < p.lo) | (u > p.hi))) for p in probs
              for u in [np.linalg.lstsq(p.B, p.nu, rcond=None)[0]])
    assert out > 50


def test_load_spec_accepts_names_and_module_paths_and_says_what_is_wrong():
    from tiltalloc.alloc.allocators.builtin import Pinv

    assert load_spec("pinv") == "pinv"
    assert load_spec("tiltalloc.alloc.allocators.builtin:Pinv") is Pinv
    assert load_spec("tiltalloc.alloc.allocators.builtin:qp") == "qp"
    for spec, what in [("nosuch", "unknown allocator 'nosuch'; registered: "),
                       ("no_such_module_x:Thing", "cannot import module 'no_such_module_x'"),
                       ("tiltalloc.alloc.allocators.builtin:Nope", "has no attribute 'Nope'"),
                       ("tiltalloc.alloc.allocators.builtin:kernel", "not an Allocator"),
                       (":", "empty module or name")]:
        with pytest.raises(ValueError, match=re.escape(what)):
            load_spec(spec)


def test_the_random_starts_go_through_the_sweep_engine(monkeypatch):
    """Each start is one task of the engine's ``execute(fn, tasks, on_result, ...)``, run in
    this process unless a scheduler is named; the records are those of the same starts
    simulated one by one here."""
    from tiltalloc.testing import DURATION, TRACK_AFTER, random_starts
    from tiltalloc.testing import assertions as A

    draws = random_starts("gait", 3, seed=4)
    plain = [simulate("gait", "pinv", duration=DURATION, overrides=ov) for ov in draws]
    calls = []

    def execute(fn, tasks, on_result, *, scheduler=None, in_process=False, total=None):
        calls.append((scheduler, in_process, total))
        for task in reversed(list(tasks)):  # completion order is not submission order
            on_result(task, fn(*task))
        return "in process"

    monkeypatch.setattr(A, "execute", execute)
    via = assert_converges_from("gait", "pinv", starts=3, seed=4)
    assert calls == [(None, True, 3)]
    assert [r["overrides"] for r in via] == draws
    assert [r["max_error"] for r in via] == [float(np.max(r["err"][r.t >= TRACK_AFTER]))
                                             for r in plain]


def _boundary_errors(loop, position, velocity, n_p=8, n_v=16):
    """Largest error after 20 s of pinv from starts on the boundary of the neighbourhood."""
    from tiltalloc.testing import DURATION, TRACK_AFTER

    out = []
    for a in np.linspace(0, 2 * np.pi, n_p, endpoint=False):
        for b in np.linspace(0, 2 * np.pi, n_v, endpoint=False):
            ov = {"initial.position": [position * np.cos(a), position * np.sin(a)],
                  "initial.velocity": [velocity * np.cos(b), velocity * np.sin(b)]}
            r = simulate(loop, "pinv", duration=DURATION, every=10, overrides=ov)
            out.append(r["err"][r.t >= TRACK_AFTER].max() if r.ok else np.inf)
    return np.array(out)


@pytest.mark.parametrize("loop", ["fl3", "gait", "fl4"])
def test_pinv_converges_from_the_whole_neighbourhood_of_the_random_starts(loop):
    """The documented neighbourhood is one where the built-in pinv converges from every
    start (its boundary, where the starts are hardest, on a grid of directions)."""
    from tiltalloc.testing import START_POSITION, START_VELOCITY, TRACK_TOL

    assert _boundary_errors(loop, START_POSITION, START_VELOCITY).max() <= TRACK_TOL
    if loop == "fl3":  # and not much further: half as fast again, some starts are lost
        assert _boundary_errors(loop, START_POSITION, 1.5 * START_VELOCITY).max() > 1.0


@pytest.mark.parametrize("loop", ["fl3", "gait", "fl4"])
def test_the_mass_mismatch_bound_holds_the_loops_own_offset(loop):
    """The battery's bound under a 10 % mass mismatch, checked without the realism keys: the
    controller's loop (model mass) drives a plant of another mass, integrated by SciPy.  The
    loop settles at a steady offset below MISMATCH_TOL, and not far below: a bound of the
    right size, not one nothing can fail."""
    from scipy.integrate import solve_ivp

    from tiltalloc.alloc import ClosedLoop, load_scenario
    from tiltalloc.testing import DURATION, MASS_MISMATCH, MISMATCH_TOL, TRACK_AFTER

    sc = load_scenario(loop)
    ref = sc.reference
    for sign in (1, -1):
        ctrl = ClosedLoop(sc, "pinv")
        plant = ClosedLoop(sc.with_overrides(
            {"vehicle.mass": sc.get("vehicle.mass") * (1 + sign * MASS_MISMATCH)}), "pinv")

        def rhs(t, s, ctrl=ctrl, plant=plant):
            return plant.derivative(t, s, ctrl.control(t, s)[0])

        t = np.linspace(TRACK_AFTER, DURATION, 26)
        sol = solve_ivp(rhs, (0.0, DURATION), sc.initial_state(), t_eval=t, rtol=1e-7,
                        atol=1e-9)
        assert sol.success
        p_ref = np.array([ref.evaluate(ti)[0] for ti in t])
        err = np.hypot(sol.y[0] - p_ref[:, 0], sol.y[1] - p_ref[:, 1])
        assert 0.1 * MISMATCH_TOL < err.max() < MISMATCH_TOL
        assert np.ptp(err) < 1e-2 * err.max()  # settled: a steady offset, not a drift
