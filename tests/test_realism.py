"""Realism features (issue 9): plant/controller split, motors, faults, sampled control and
delay, noise, wind.  Every reference is computed here independently of the simulator."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.alloc import AllocationResult, Allocator, load_scenario, simulate
from tiltalloc.alloc.scenario import SCENARIO_KEYS
from tiltalloc.analysis import metrics as M
from tiltalloc.cli import main

# the module-scoped fixture `fault_runs` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_realism")

REALISM_DEFAULTS = {
    "motor.time_constant": 0.0, "motor.max_rate": "inf", "fault.time": "inf",
    "fault.propeller": 2, "fault.kind": "loss", "fault.effectiveness": 0.0,
    "fault.detection_delay": 0.0, "controller.rate": 0.0, "controller.delay": 0,
    "noise.position": 0.0, "noise.velocity": 0.0, "noise.omega": 0.0, "noise.tilt": 0.0,
    "noise.seed": 0, "disturbance.force": "0,0", "disturbance.gust_amplitude": 0.0,
    "disturbance.gust_frequency": 0.0,
}


@pytest.mark.parametrize("scenario, allocator, sets", [
    ("fl3", "pinv", []), ("fl3", "qp", ["limits.omega_min=20"]),
    ("fl3", "nullspace", ["controller.sampled=true"]), ("gait", "pinv", []),
    ("fl4", "pinv", ["plant.saturation=clamp"]), ("ellipse", "qp", []),
])
def test_every_key_at_its_default_changes_no_bit(scenario, allocator, sets):
    sc = load_scenario(scenario)
    veh = sc.data["vehicle"]
    explicit = dict(REALISM_DEFAULTS, **{
        "plant.mass": veh["mass"], "plant.k_f": f"{veh['k_f']!r},{veh['k_f']!r}",
        "plant.inertia_top": veh["inertia_top"], "plant.inertia_bottom": veh["inertia_bottom"],
        "plant.theta": repr(veh["theta"])})
    plain = simulate(scenario, allocator, duration=30.0, overrides=sets)
    same = simulate(scenario, allocator, duration=30.0,
                    overrides=sets + [f"{k}={v}" for k, v in explicit.items()])
    assert plain.columns == same.columns
    assert np.array_equal(plain.data, same.data)


# --- plant/controller split -------------------------------------------------------------

def _fl3_mismatched(m_ctrl, m_plant, F=(0.0, 0.0)):
    """The FL3 + pinv loop written out from the paper: controller model mass m_ctrl,
    plant mass m_plant (and an optional constant force F on the plant)."""
    kf, th, r, R, W = 0.001, math.pi / 6, 0.5, 10.0, 1.0
    k1, k2, k3 = 3.0, 3.0, 1.0
    J = np.diag([math.cos(th), math.sin(th)]) @ np.array([[kf, kf], [kf, -kf]])

    def rot(p):
        return np.array([[math.cos(p), -math.sin(p)], [math.sin(p), math.cos(p)]])

    def f(t, s):
        p, v, w, al = s[0:2], s[2:4], s[4:6], s[6]
        phi = (1 - r) * al
        q = w ** 2
        a_c = rot(phi) @ J @ q / m_ctrl  # the controller's acceleration, from its model
        B = np.hstack([rot(phi) @ J @ np.diag(2 * w) / m_ctrl,
                       ((1 - r) * rot(phi + math.pi / 2) @ J @ q / m_ctrl)[:, None]])
        c, sn = math.cos(W * t), math.sin(W * t)
        pr = np.array([R - R * c, -R * sn])
        vr = np.array([R * W * sn, -R * W * c])
        ar = np.array([R * W ** 2 * c, R * W ** 2 * sn])
        jr = np.array([-R * W ** 3 * sn, R * W ** 3 * c])
        nu = jr + k1 * (ar - a_c) + k2 * (vr - v) + k3 * (pr - p)
        u = B.T @ np.linalg.solve(B @ B.T, nu)
        a_p = rot(phi) @ J @ q / m_plant + np.asarray(F) / m_plant
        return np.concatenate([v, a_p, u])

    return f


@pytest.mark.slow
def test_mass_error_leaves_the_offset_scipy_predicts():
    res = simulate("fl3", "pinv", duration=100.0, overrides=["plant.mass=1.1"])
    sc = load_scenario("fl3")
    sol = solve_ivp(_fl3_mismatched(1.0, 1.1), (0.0, 100.0), sc.initial_state(),
                    method="DOP853", rtol=1e-10, atol=1e-10, t_eval=[90.0, 100.0])
    assert sol.success
    R = 10.0
    e_ref = [math.hypot(R - R * math.cos(t) - sol.y[0, i], -R * math.sin(t) - sol.y[1, i])
             for i, t in enumerate(sol.t)]
    e_sim = res["err"][-1]
    print(f"mass mismatch offset at 100 s: simulated {e_sim:.6f} m, SciPy {e_ref[1]:.6f} m")
    assert e_ref[1] > 0.1                           # no integral action: a nonzero offset ...
    assert abs(e_ref[1] - e_ref[0]) < 1e-4          # ... that has settled
    assert e_sim == pytest.approx(e_ref[1], rel=1e-4)
    m = M.compute_metrics(res)
    assert m.verdict in ("offset", "tracks")  # bounded, not growing: never "diverges"


def test_wind_offset_is_k1_F_over_k3_m():
    # Controller: nu = j_r + k1 (a_r - a_c) + k2 e_v + k3 e_p with a_c its thrust estimate and
    # a_c' = nu.  The plant adds F/m: e'' = a_r - a_c - F/m, so
    # e^(3) = j_r - nu = -k1 (e'' + F/m) - k2 e' - k3 e, whose rest point is e = -k1 F/(k3 m).
    k1, k3, m, F = 3.0, 1.0, 1.0, np.array([0.5, 0.0])
    e_expected = -k1 * F / (k3 * m)
    assert np.linalg.norm(e_expected) == pytest.approx(1.5)
    res = simulate("fl3", "pinv", duration=100.0, overrides=["disturbance.force=0.5,0"])
    e = np.array([res["x_ref"][-1] - res["x"][-1], res["y_ref"][-1] - res["y"][-1]])
    np.testing.assert_allclose(e, e_expected, atol=1e-5)
    assert M.compute_metrics(res).verdict == "offset"


@pytest.mark.parametrize("scenario, gain", [
    # the same derivation per loop: the force enters as an acceleration error the controller
    # does not see; at rest the position term balances it, e = -c F / (k_p m), where c is the
    # gain on the acceleration error (gait: 1, the unseen force adds to the commanded a)
    ("gait", lambda k: 1.0 / k[1]), ("fl4", lambda k: k[1] / k[3]),
])
def test_wind_offset_in_the_other_loops(scenario, gain):
    k = load_scenario(scenario).get("controller.gains")
    res = simulate(scenario, "pinv", duration=60.0, overrides=["disturbance.force=0,0.4"])
    e = np.array([res["x_ref"][-1] - res["x"][-1], res["y_ref"][-1] - res["y"][-1]])
    np.testing.assert_allclose(e, [0.0, -gain(k) * 0.4 / 1.0], atol=1e-4)


def test_gust_oscillates_about_the_offset():
    res = simulate("fl3", "pinv", duration=100.0, overrides=[
        "disturbance.force=0.5,0", "disturbance.gust_amplitude=0.2",
        "disturbance.gust_frequency=0.05"])
    tail = res["t"] > 50
    ex = res["x_ref"][tail] - res["x"][tail]
    # from e^(3) = -k1 (e'' + F/m) - k2 e' - k3 e: E(s) / F(s) = -k1 / (m (s^3 + k1 s^2 +
    # k2 s + k3)) = -3 / (s + 1)^3 at the default gains; the gust's amplitude is scaled by
    # |G(i w)| at w = 2 pi 0.05 rad/s, about the -1.5 m of the mean wind
    w = 2 * math.pi * 0.05
    gain = 3.0 / abs((1j * w + 1.0) ** 3)
    assert 0.5 * (ex.max() - ex.min()) == pytest.approx(0.2 * gain, rel=2e-2)
    assert 0.5 * (ex.max() + ex.min()) == pytest.approx(-1.5, rel=2e-2)


# --- motors -------------------------------------------------------------------------------

def _converges(tau, duration=60.0):
    r = simulate("fl3", "pinv", duration=duration, overrides=[f"motor.time_constant={tau!r}"])
    return r.ok and r["err"][-1] < 1e-2


@pytest.mark.slow
def test_motor_lag_tracks_at_20ms_and_bisection_finds_the_limit():
    res = simulate("fl3", "pinv", duration=100.0, overrides=["motor.time_constant=0.02"])
    assert res.ok and res["err"][-1] < 1e-5
    # omega1/omega2 are the realised speeds; the commanded ones are their own columns
    assert "omega1_cmd" in res.columns and "fault" in res.columns
    lag = res["omega1_cmd"][5:50] - res["omega1"][5:50]
    assert np.all(np.abs(lag) > 0)  # the lag is there during the transient
    # realised speed follows the command with omega' = (cmd - omega) / tau
    t = res["t"]
    i = 20
    dw = (res["omega1"][i + 1] - res["omega1"][i - 1]) / (t[i + 1] - t[i - 1])
    assert dw == pytest.approx((res["omega1_cmd"][i] - res["omega1"][i]) / 0.02, rel=0.05)
    lo, hi = 0.02, 2.0
    assert _converges(lo) and not _converges(hi)
    while hi - lo > 0.005:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _converges(mid) else (lo, mid)
    print(f"FL3 + pinv stops converging at motor.time_constant = {lo:.3f}..{hi:.3f} s")
    assert 0.02 < lo < hi < 2.0


def test_rate_cap_is_a_qp_bound_but_not_a_pinv_one():
    sets = ["motor.max_rate=150"]
    qp = simulate("fl3", "qp", duration=5.0, every=1, overrides=sets)
    pinv = simulate("fl3", "pinv", duration=5.0, every=1, overrides=sets)
    assert np.max(np.abs(qp["domega1"])) <= 150 + 1e-9
    assert np.max(np.abs(qp["domega2"])) <= 150 + 1e-9
    assert np.max(np.abs(pinv["domega1"])) > 200  # pinv commands past the cap ...
    # ... and the plant caps it: the realised speed never moves faster than the cap
    for res in (qp, pinv):
        rate = np.abs(np.diff(res["omega1"]) / np.diff(res["t"]))
        assert rate.max() <= 150 * (1 + 1e-9)


# --- faults -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fault_runs():
    out = {}
    for al in ("pinv", "qp"):
        for dd in ("0.1", "inf"):
            out[al, dd] = simulate("fl3-fault", al, overrides=[f"fault.detection_delay={dd}"])
    return out


@pytest.mark.parametrize("allocator", ["pinv", "qp"])
def test_detected_loss_flies_the_single_thrust_orbit(fault_runs, allocator):
    res = fault_runs[allocator, "0.1"]
    s = res.summary()
    # single-thrust orbit: K_F omega1^2 / m = V^2 / R, so omega1 = 100 rad/s at m = 1
    m, kf, V, R = 1.0, 0.001, 10.0, 10.0
    w1 = math.sqrt(m * V ** 2 / R / kf)
    assert w1 == pytest.approx(100.0)
    assert res["omega1"][-1] == pytest.approx(w1, rel=1e-6)
    assert s["final_q1"] == pytest.approx(w1 ** 2, rel=1e-6)
    # thrust 1 points from the vehicle to the centre: phi + theta along (centre - p)
    phi = 0.5 * res["alpha"][-1]
    to_c = math.atan2(0.0 - res["y"][-1], 10.0 - res["x"][-1])
    d = (phi + math.pi / 6 - to_c + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) < 1e-5
    assert res["fault"][-1] == 2 and res["fault"][0] == 0
    assert s["fault_recovered"] and 1.0 < s["recovery_time"] < 30.0
    assert s["recovered_error"] < 0.1 and res["err"][-1] < 1e-5
    assert 1.0 < s["fault_peak_error"] < 5.0
    print(f"{allocator}: fault recovered after {s['recovery_time']:.3g} s, peak error "
          f"{s['fault_peak_error']:.3g} m, RMS after {s['recovered_error']:.3g} m")
    m = M.compute_metrics(res)
    assert m.verdict == "tracks" and "recovered" in m.reason


@pytest.mark.parametrize("allocator", ["pinv", "qp"])
def test_undetected_loss_loses_the_circle(fault_runs, allocator):
    res = fault_runs[allocator, "inf"]
    s = res.summary()
    t, e = res["t"], res["err"]
    assert not s["fault_recovered"] and s["recovery_time"] is None
    assert res["fault"][-1] == 1  # failed, never detected
    assert e[-1] > 1.0 and e[t > 50].max() > 5.0
    print(f"{allocator}, never detected: peak error {e[t > 50].max():.3g} m at t = "
          f"{t[t > 50][np.argmax(e[t > 50])]:.3g} s, {e[-1]:.3g} m at the end")
    m = M.compute_metrics(res)
    assert m.verdict == "unrecovered" and "not recovered" in m.reason


def test_stuck_propeller_holds_its_speed():
    # during the transient, where the loop moves the speeds
    res = simulate("fl3", "qp", duration=60.0, overrides=[
        "fault.time=1", "fault.kind=stuck", "fault.propeller=1", "fault.detection_delay=0.5"])
    t = res["t"]
    after = t >= 1.0 + 0.02
    assert np.ptp(res["omega1"][after]) == 0.0      # the realised speed is frozen
    assert np.ptp(res["omega1_cmd"][after]) > 0.0   # the command (before detection) is not
    assert res["omega1"][-1] == pytest.approx(res["omega1"][np.argmax(t >= 1.0) - 1], rel=0.05)
    assert np.all(res["domega1"][t >= 1.5] == 0.0)  # detected: the input is pinned
    assert res["fault"][-1] == 2


# --- sampled control and delay ------------------------------------------------------------

def test_100hz_sampled_control_stays_within_1_percent_of_continuous():
    for dt in (0.01, 0.001):  # one step per sample, and ten
        cont = simulate("fl3", "pinv", duration=10.0, dt=dt, every=1)
        samp = simulate("fl3", "pinv", duration=10.0, dt=dt, every=1,
                        overrides=["controller.rate=100"])
        assert np.max(np.abs(samp["err"] - cont["err"])) <= 0.01 * np.max(cont["err"])
    # and the sampled run really is held: between samples the input does not change
    u = samp["domega1"][:200]
    assert np.all(u[1:10] == u[0]) and u[10] != u[0]


def test_controller_sampled_is_rate_one_over_dt():
    a = simulate("fl3", "pinv", duration=5.0, sampled=True)
    b = simulate("fl3", "pinv", duration=5.0, overrides=["controller.rate=100"])
    assert np.array_equal(a.data, b.data)


def _first_unstable_delay(sets, duration):
    for d in range(0, 60):
        r = simulate("fl3", "pinv", duration=duration,
                     overrides=sets + ["controller.rate=100", f"controller.delay={d}"])
        if not r.ok or r["err"][-1] > 1.0:
            return d
    return None


@pytest.mark.slow
def test_growing_delay_destabilises():
    d0 = _first_unstable_delay([], 100.0)
    # on the orbit from the start (no transient through small omega), for the linear margin
    w = math.sqrt(10.0 / (0.001 * math.cos(math.pi / 6) * 2))
    d1 = _first_unstable_delay(["initial.velocity=0,-10", f"initial.omega={w!r},{w!r}"],
                               200.0)
    print(f"first unstable delay at 100 Hz: {d0} samples from the paper's start, {d1} "
          "samples starting on the orbit")
    assert d0 is not None and d0 >= 1
    assert d1 is not None and d1 > d0
    # a loose check against the linear delay margin of the outer loop, phase margin over
    # crossover of L(s) = (k1 s^2 + k2 s + k3) / s^3 at k = (3, 3, 1): |L(i w_c)| = 1 solves
    # (1 - 3 w^2)^2 + 9 w^2 = w^6
    roots = np.roots([1, 0, -9, 0, -3, 0, -1])
    w_c = max(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
    pm = math.pi + math.atan2(3.0 * w_c, 1.0 - 3.0 * w_c ** 2) - 1.5 * math.pi
    margin = pm / w_c
    assert 0.5 * margin < d1 * 0.01 < 1.5 * margin, (d1, margin)


# --- noise --------------------------------------------------------------------------------

NOISE = ["noise.position=0.01", "noise.velocity=0.01", "noise.omega=1", "noise.tilt=0.001"]


def test_noise_is_reproducible_from_its_seed(tmp_path):
    paths = []
    for i, seed in enumerate((3, 3, 4)):
        res = simulate("fl3-real", "qp", duration=5.0, overrides=[f"noise.seed={seed}"])
        paths.append(res.to_csv(tmp_path / f"{i}.csv"))
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b and a != c


def test_noise_is_independent_of_every_and_of_the_driver():
    for sets in (NOISE, NOISE + ["controller.rate=50"]):
        fine = simulate("fl3", "pinv", duration=3.0, every=1, overrides=sets)
        coarse = simulate("fl3", "pinv", duration=3.0, every=7, overrides=sets)
        np.testing.assert_array_equal(fine.data[::7], coarse.data[:len(fine.data[::7])])
    for sets in (NOISE, NOISE + ["controller.rate=50"]):
        c = simulate("fl3", "pinv", duration=1.0, every=1, overrides=sets)
        py = simulate("fl3", NumpyPinv(), duration=1.0, every=1, overrides=sets)
        np.testing.assert_allclose(py.data[:, :11], c.data[:, :11], rtol=1e-7, atol=1e-7)


def test_error_statistics_scale_linearly_with_small_noise():
    base = simulate("fl3", "pinv", duration=30.0, every=1)

    def dev(level):
        r = simulate("fl3", "pinv", duration=30.0, every=1, overrides=[
            f"noise.position={1e-4 * level!r}", f"noise.velocity={1e-4 * level!r}",
            f"noise.omega={1e-2 * level!r}", f"noise.tilt={1e-5 * level!r}", "noise.seed=7"])
        d = np.hypot(r["x"] - base["x"], r["y"] - base["y"])[r["t"] > 10]
        return np.sqrt(np.mean(d ** 2)), np.max(d)

    (r1, m1), (r2, m2), (r4, _) = dev(1.0), dev(2.0), dev(4.0)
    assert r1 > 0
    assert r2 / r1 == pytest.approx(2.0, rel=1e-2) and r4 / r1 == pytest.approx(4.0, rel=2e-2)
    assert m2 / m1 == pytest.approx(2.0, rel=1e-2)


# --- the built-in scenarios, the Python driver, the key table, bad input ------------------

class NumpyPinv(Allocator):
    def allocate(self, problem):
        return AllocationResult(np.linalg.pinv(problem.B) @ problem.nu, 0)


def test_python_allocator_runs_the_same_realistic_loop():
    c = simulate("fl3-real", "pinv", duration=2.0)
    p = simulate("fl3-real", NumpyPinv(), duration=2.0)
    assert c.columns == p.columns
    np.testing.assert_allclose(p.data, c.data, rtol=1e-7, atol=1e-7)


def test_fl3_real_tracks_with_an_offset_for_every_allocator():
    for al in ("pinv", "nullspace", "qp"):
        res = simulate("fl3-real", al, duration=60.0)
        assert res.ok
        # 5 % mass error and 0.5 N of wind: an offset near (and above) the wind's 1.5 m
        assert 1.0 < res["err"][-1] < 3.0
        assert M.compute_metrics(res).verdict == "offset"
        assert np.all(np.abs(np.diff(res["omega1"]) / 0.01) <= 2000 * (1 + 1e-9))


def test_scenarios_lists_every_realism_key_with_its_unit(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "fl3-fault" in out and "fl3-real" in out
    # the planar block only: the 3-D loop's block lists keys of the same names (its own
    # plant.k_f, motor.*, ...) with their 3-D meaning
    planar = []
    for ln in out.split("--set keys:\n", 1)[1].splitlines():
        if not ln.startswith("  "):
            break
        planar.append(ln)
    assert planar
    lines = {ln.split()[0]: ln for ln in planar}
    for key, f in SCENARIO_KEYS.items():
        if key.split(".")[0] in ("motor", "fault", "noise", "disturbance") or key in (
                "controller.rate", "controller.delay") or (key.startswith("plant.")
                                                          and key != "plant.saturation"):
            assert key in lines, key
            assert f.help and f.help in lines[key]
            if f.unit:
                assert f"[{f.unit}]" in lines[key]


@pytest.mark.parametrize("setting, words", [
    ("fault.propeller=3", "fault.propeller"),
    ("fault.effectiveness=1.5", "fault.effectiveness"),
    ("fault.effectiveness=-0.1", "fault.effectiveness"),
    ("motor.time_constant=-0.01", "motor.time_constant"),
    ("controller.delay=-1", "controller.delay"),
    ("controller.rate=30", "whole multiple of sim.dt"),
    ("noise.position=-0.01", "noise.position"),
    ("noise.omega=-1", "noise.omega"),
    ("noise.seed=1.5", "noise.seed"),
    ("fault.kind=melted", "fault.kind"),
])
def test_bad_realism_input_exits_2_with_one_line(capsys, setting, words):
    assert main(["simulate", "fl3", "--set", setting, "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_delay_without_a_rate_is_bad_input(capsys):
    assert main(["simulate", "fl3", "--set", "controller.delay=1"]) == 2
    assert "controller.rate" in capsys.readouterr().err


def test_offset_and_growth_verdict_rules():
    base = dict(scenario="fl3", allocator="x", duration=100.0, final_error=2.0,
                min_tail_error=1.9, tail_start=10.0, tail_start_error=2.0,
                time_at_limit=0.0, final_split=0.0, split_rate=0.0)
    steady = M.RunMetrics(**base, early_tail_error=2.0, late_tail_error=2.05)
    growing = M.RunMetrics(**base, early_tail_error=1.5, late_tail_error=2.0)
    falling = M.RunMetrics(**base, early_tail_error=4.0, late_tail_error=2.5)
    assert M.verdict(steady)[0] == "offset"
    assert M.verdict(growing)[0] == "diverges"
    assert M.verdict(falling)[0] == "tracks" and "still converging" in M.verdict(falling)[1]


def test_simulate_says_when_a_fault_is_not_recovered(capsys):
    assert main(["simulate", "fl3-fault", "--set", "fault.detection_delay=inf",
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "fault" in out and "NOT recovered" in out
    assert main(["simulate", "fl3-fault", "--no-progress"]) == 0
    assert "recovered after" in capsys.readouterr().out
