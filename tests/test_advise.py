"""Issue 26, the user's question: limits of the start, tail effort, the drift prediction
against the limits, the gait allocator's limits under a motor lag, the registry's scenario
lists, units, and ``tiltalloc advise`` on the user's scenario file."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import trapezoid

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import SCENARIO_KEYS, builtin_scenarios, load_scenario
from tiltalloc.alloc.simulator import simulate

ROOT = Path(__file__).resolve().parents[1]
USER = ROOT / "examples" / "scenarios" / "ellipse-1.5kg-limited.toml"


# --- limits: a start outside the scenario's own limits is bad input ----------------------

def test_initial_omega_above_omega_max_is_bad_input_naming_the_key():
    with pytest.raises(ConfigError, match=r"initial\.omega=200,200 .*omega1 = 200 rad/s is "
                       r"above limits\.omega_max=120"):
        load_scenario("ellipse", ["limits.omega_max=120"])


def test_initial_omega_below_omega_min_is_bad_input():
    with pytest.raises(ConfigError, match=r"initial\.omega.*omega2 = 10 rad/s is below "
                       r"limits\.omega_min=30"):
        load_scenario("fl3", ["limits.omega_min=30", "initial.omega=200,10"])


def test_bounds_are_closed():
    sc = load_scenario("fl3", ["limits.omega_min=200", "limits.omega_max=300"])
    assert sc.get("initial.omega") == [200.0, 200.0]
    sc = load_scenario("fl3", ["limits.omega_max=200"])
    assert sc.get("limits.omega_max") == 200.0
    load_scenario("fl4", ["initial.omega=0,0"])  # omega = omega_min = 0


def test_gait_loop_checks_initial_omega_only_when_it_is_a_state():
    # the gait loop's state is position and velocity: initial.omega starts the motors only
    load_scenario("gait", ["limits.omega_max=120"])
    with pytest.raises(ConfigError, match=r"initial\.omega"):
        load_scenario("gait", ["limits.omega_max=120", "motor.time_constant=0.05"])


def test_3d_hover_outside_the_limits_is_bad_input():
    # the tilt-rotor hovers at omega_h = sqrt(m g / (4 K_F)) (design section 10)
    w_h = math.sqrt(0.429 * 9.8 / (4 * 8.048e-6))
    with pytest.raises(ConfigError, match=r"hover.*above limits\.omega_max=300"):
        load_scenario("tiltrotor", ["limits.omega_max=300"])
    with pytest.raises(ConfigError, match=r"below limits\.omega_min=400"):
        load_scenario("tiltrotor", ["limits.omega_min=400"])
    sc = load_scenario("tiltrotor", [f"limits.omega_max={w_h + 1e-3}"])
    assert sc.get("limits.omega_max") > w_h


def test_every_builtin_and_the_user_scenario_load():
    for name in builtin_scenarios():
        load_scenario(name)
    sc = load_scenario(USER)
    lo, hi = sc.get("limits.omega_min"), sc.get("limits.omega_max")
    assert (lo, hi) == (30.0, 120.0)
    assert all(lo <= w <= hi for w in sc.get("initial.omega"))


def test_limits_bad_input_exits_2_with_one_line(run_cli):
    rc, out, err = run_cli("simulate", "ellipse", "--set", "limits.omega_max=120")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "initial.omega" in err and "limits.omega_max" in err


# --- effort over the tail ----------------------------------------------------------------

def test_tail_effort_is_the_time_mean_after_the_transient():
    from tiltalloc.analysis import metrics as M

    res = simulate("fl3", "pinv", duration=20.0)
    m = M.compute_metrics(res)
    t = res["t"]
    q = res["omega1"] ** 2 + res["omega2"] ** 2
    tail = t >= 10.0  # min(10 s, half of 20 s)
    assert m.tail_start == 10.0
    ref_tail = trapezoid(q[tail], t[tail]) / (t[tail][-1] - t[tail][0])
    ref_all = trapezoid(q, t) / (t[-1] - t[0])
    assert m.tail_effort == pytest.approx(ref_tail, rel=1e-12)
    assert m.mean_effort == pytest.approx(ref_all, rel=1e-12)
    assert m.tail_effort != pytest.approx(m.mean_effort, rel=1e-3)  # the transient differs


def test_compare_shows_tail_effort_beside_the_whole_run(run_cli, tmp_path):
    out_json = tmp_path / "c.json"
    rc, out, err = run_cli("compare", "fl3", "--allocators", "pinv,nullspace",
                           "--duration", "12", "--json", out_json, "--no-progress")
    assert rc == 0, err
    assert "mean ω1²+ω2²" in out and "tail mean" in out and "tail = t >= 6 s" in out
    rows = json.loads(out_json.read_text())["rows"]
    assert all(r["tail_effort"] > 0 and r["mean_effort"] > 0 for r in rows)


# --- the drift prediction against the limits ---------------------------------------------

def test_limit_check_flags_an_end_state_above_omega_max():
    from tiltalloc.analysis.drift import limit_check

    sc = load_scenario(USER)
    end = {"q1": 134.0 ** 2, "q2": 60.0 ** 2}
    t = np.array([0.0, 1.0, 2.0])
    q = np.array([[100.0 ** 2, 119.0 ** 2, 121.0 ** 2], [90.0 ** 2, 80.0 ** 2, 70.0 ** 2]])
    lim = limit_check(sc, end, t, q)
    assert lim["end_outside"] == "omega1 = 134 rad/s > limits.omega_max = 120"
    assert lim["first_outside_time"] == 2.0
    inside = limit_check(sc, {"q1": 100.0 ** 2, "q2": 30.0 ** 2}, t[:2], q[:, :2])
    assert inside["end_outside"] is None and inside["first_outside_time"] is None
    low = limit_check(sc, {"q1": 100.0 ** 2, "q2": 29.0 ** 2}, t[:1], q[:, :1])
    assert low["end_outside"] == "omega2 = 29 rad/s < limits.omega_min = 30"


@pytest.mark.slow
def test_drift_analysis_says_when_its_end_state_is_outside_the_limits():
    """fl3 + pinv drifts to one thrust alone (design section 7): omega2 -> 0, below an
    omega_min of 30 that pinv ignores."""
    from tiltalloc.analysis.cli import _drift_lines
    from tiltalloc.analysis.drift import drift_analysis

    dr = drift_analysis(load_scenario("fl3", ["limits.omega_min=30"]), "pinv")
    assert dr.end_state["kind"] == "one thrust alone"
    assert dr.limits["end_outside"] == "omega2 = 0 rad/s < limits.omega_min = 30"
    assert dr.to_dict()["limits"]["end_outside"] == dr.limits["end_outside"]
    assert any("outside the limits predicted: omega2 = 0 rad/s" in ln for ln in _drift_lines(dr))


# --- the gait allocator's limits: exact without a motor lag, passed with one ---------------

def test_gait_allocator_keeps_omega_min_without_a_motor_lag_only():
    sc = load_scenario(USER, ["controller.rate=0", "controller.delay=0"])
    ideal = simulate(sc.with_overrides({"motor.time_constant": 0.0}), "gait", duration=20.0)
    lagged = simulate(sc, "gait", duration=20.0)
    w_ideal = np.minimum(ideal["omega1"], ideal["omega2"]).min()
    w_lag = np.minimum(lagged["omega1"], lagged["omega2"]).min()
    assert w_ideal >= 30.0 * (1 - 1e-9)
    assert w_lag < 30.0 - 0.5  # the README's claim is scoped to "without a motor lag"


# --- scenario lists from the registry; units ---------------------------------------------

@pytest.mark.parametrize("command", ["compare", "analyze", "simulate", "advise"])
def test_help_lists_every_builtin(run_cli, command):
    rc, out, _ = run_cli(command, "--help")
    assert rc == 0
    flat = " ".join(out.split()).replace("- ", "-")  # argparse wraps at hyphens
    for name in builtin_scenarios():
        assert name in flat, name


def test_scenarios_gives_units(run_cli):
    rc, out, _ = run_cli("scenarios")
    assert rc == 0
    for key, unit in (("vehicle.mass", "kg"), ("vehicle.k_f", "N s^2"),
                      ("vehicle.inertia_top", "kg m^2"), ("vehicle.theta", "rad"),
                      ("limits.omega_max", "rad/s"), ("initial.omega", "rad/s"),
                      ("sim.dt", "s")):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(key + " "))
        assert f"[{unit}]" in line, line
    assert all(f.unit for k, f in SCENARIO_KEYS.items() if k.startswith("vehicle."))


# --- advise --------------------------------------------------------------------------------

def test_advise_user_scenario_table_and_json(run_cli, tmp_path):
    out_json = tmp_path / "a.json"
    rc, out, err = run_cli("advise", USER, "--starts", "3", "--duration", "12",
                           "--no-stability", "--json", out_json, "--no-progress")
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("advise ellipse-1.5kg-limited: 50 Hz, 1 sample delay, 50 ms "
                               "motors, omega in [30, 120] rad/s")
    assert "rests on: 3 starts" in lines[1] and "12 s each" in lines[1]
    head = next(ln for ln in lines if ln.startswith("#"))
    for col in ("allocator", "tracks", "tail effort", "drift", "at limit", "stable on orbit",
                "verdict"):
        assert col in head
    doc = json.loads(out_json.read_text())
    names = [r["allocator"] for r in doc["rows"]]
    assert set(names) == {"pinv", "wpinv", "nullspace", "qp", "rpi", "gait"}
    assert [r["rank"] for r in doc["rows"]] == list(range(1, len(names) + 1))
    shares = [r["tracks_share"] for r in doc["rows"]]
    assert shares == sorted(shares, reverse=True)
    assert all(len(r["start_verdicts"]) == 3 for r in doc["rows"])
    assert doc["best"] == names[0] and doc["rows"][0]["tracks_share"] > 0
    by = {r["allocator"]: r for r in doc["rows"]}
    assert by["gait"]["verdict"] == "saturates"  # min omega 25 < 30 under the lag
    # table rows in rank order
    body = [ln.split()[1] for ln in lines if ln[:1].isdigit()]
    assert body == names


def test_advise_exits_1_when_no_allocator_tracks(run_cli):
    rc, out, err = run_cli("advise", USER, "--allocators", "gait", "--starts", "2",
                           "--duration", "12", "--no-stability", "--no-progress")
    assert rc == 1
    assert "answer: no allocator tracks" in out
    assert err.strip().splitlines()[-1].startswith("tiltalloc: no allocator tracks")


@pytest.mark.parametrize("args", [
    ["--set", "initial.omega=200,200"],        # outside the user's limits
    ["--allocators", "nosuch"],
    ["--starts", "0"],
])
def test_advise_bad_input_exits_2_with_one_line(run_cli, args):
    rc, out, err = run_cli("advise", USER, *args, "--no-stability", "--no-progress")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("tiltalloc: error:")


def test_advise_api_json_and_plot():
    import tiltalloc

    adv = tiltalloc.advise(USER, ["pinv", "nullspace"], starts=2, duration=12.0,
                           stability_analysis=False)
    assert isinstance(adv, tiltalloc.Advice)
    assert adv.best in ("pinv", "nullspace")
    d = adv.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["start_positions"][0] == [0.0, 0.0]
    assert math.hypot(*d["start_positions"][1]) == pytest.approx(1.0)
    fig = adv.plot()
    assert fig.axes
    with pytest.raises(ConfigError, match="starts"):
        tiltalloc.advise(USER, ["pinv"], starts=1.5)


@pytest.mark.slow
def test_advise_with_the_orbit_analyses_on_the_circle(run_cli, tmp_path):
    """The stability column on fl3 (the circle's orbit analyses are quick)."""
    out_json = tmp_path / "a.json"
    rc, out, err = run_cli("advise", "fl3", "--allocators", "pinv,nullspace", "--starts", "2",
                           "--duration", "20", "--stability-budget", "300", "--json", out_json,
                           "--no-progress")
    assert rc == 0, err
    rows = json.loads(out_json.read_text())["rows"]
    for r in rows:
        st = r["stability"]
        assert st["stable"] in (True, False), st
        assert st["delay_samples"] == 0 and st["motor_time_constant_s"] == 0.0
        assert "largest_stable_delay_samples" in st and "motor_lag_boundary_s" in st


@pytest.mark.parametrize("workers", [1, 2])
def test_an_orbit_analysis_over_its_cpu_budget_is_abandoned_and_said(workers):
    """advise's stability column runs on the engine (issue 19: one engine), each analysis
    within a CPU budget: one that overruns it is a 'not decided' cell, the profiling timer
    and its handler are restored, and no worker process is left."""
    import multiprocessing
    import signal

    from tiltalloc.analysis.advise import stabilities

    before = signal.getsignal(signal.SIGPROF)
    out = stabilities(load_scenario("ellipse"), ["pinv", "nullspace"], budget=0.02,
                      workers=workers)
    assert set(out) == {"pinv", "nullspace"}
    for st in out.values():
        assert st.get("timed_out") is True and st["stable"] is None, st
        assert st["cell"] == "not decided in 0.02 s"
    assert signal.getitimer(signal.ITIMER_PROF) == (0.0, 0.0)
    assert signal.getsignal(signal.SIGPROF) == before
    assert multiprocessing.active_children() == []
