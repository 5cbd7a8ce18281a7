"""The 3-D tilt-rotor loop (issue 21): model, hover, tracking, the independent scipy
reference, stiffness, state drift, limits, Shen's feedforward, refused geometries.

The references are independent of the compiled kernel: ``tests/reference3d.py`` (numpy and
scipy's ``solve_ivp``, A and J by the complex step, written from the issue's definition) and
the analytic error dynamics (s + 2)^3.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import reference3d as REF  # tests/ is on sys.path (pytest rootdir import)

import tiltalloc
from tiltalloc.alloc.allocators.base import make_allocator
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d.geometry import geometry_from_section
from tiltalloc.alloc.tilt3d.result import null_space_coordinates
from tiltalloc.alloc.tilt3d.simulate import Run3D

TIGHT = {"sim.rtol": 1e-12, "sim.atol": 1e-12}
TWO_PI = 2.0 * math.pi
COLUMNS = ("t, x, y, z, vx, vy, vz, roll, pitch, yaw, att_err, omega1, omega2, omega3, omega4, "
           "alpha1, alpha2, alpha3, alpha4, x_ref, y_ref, z_ref, err, dw1, dw2, dw3, dw4, "
           "dalpha1, dalpha2, dalpha3, dalpha4, status").split(", ")


def _run3d(name="tiltrotor", allocator="pinv", overrides=None) -> Run3D:
    sc = load_scenario(name)
    if overrides:
        sc = sc.with_overrides(overrides)
    return Run3D(sc, make_allocator(allocator, loop="fl3d"))


def _random_state(rng, run):
    s = run.s0.copy()
    s[M.S_P:M.S_P + 6] = rng.normal(size=6)
    q = rng.normal(size=4)
    s[M.S_Q:M.S_Q + 4] = q / np.linalg.norm(q)
    s[M.S_WB:M.S_WB + 3] = rng.normal(size=3)
    s[M.S_W:M.S_W + 4] *= rng.uniform(0.6, 1.4, 4)
    s[M.S_W + 4:] = rng.uniform(-0.8, 0.8, 4)
    return s


@pytest.mark.parametrize("feedforward", ["exact", "shen"])
def test_affine_form_matches_the_complex_step_reference(feedforward):
    """A and J of the compiled model equal the reference's (complex step of the dynamics,
    not a hand formula) at random states, and F, tau equal its wrench (issue 21)."""
    run = _run3d(overrides={"controller.feedforward": feedforward})
    geom = REF.tiltrotor()
    rng = np.random.default_rng(3)
    for _ in range(10):
        s = _random_state(rng, run)
        A, J = M.affine_terms(run.P, s)
        R = REF.quat_to_R(s[M.S_Q:M.S_Q + 4])
        w, al = s[M.S_W:M.S_W + 4], s[M.S_W + 4:]
        A_ref, J_ref = REF.affine(geom, R, s[M.S_WB:M.S_WB + 3], w, al,
                                  "full" if feedforward == "exact" else "shen")
        scale = np.abs(J_ref).max(axis=1, keepdims=True)
        np.testing.assert_allclose(J / scale, J_ref / scale, rtol=0, atol=1e-12)
        np.testing.assert_allclose(A, A_ref, rtol=1e-10, atol=1e-10 * np.abs(A_ref).max())
        F, tau = M.rotor_wrench(run.P, s)
        F_ref, tau_ref = REF.wrench(geom, w, al)
        np.testing.assert_allclose(np.r_[F, tau], np.r_[F_ref, tau_ref], rtol=1e-12,
                                   atol=1e-15)


def test_affine_form_is_the_time_derivative_of_the_plant():
    """(p''', w_B'') = A + J u is the derivative of the plant's (v', w_B') along its own flow
    under u, by central differences of the compiled plant (issue 21)."""
    run = _run3d()
    rng = np.random.default_rng(5)
    for _ in range(5):
        s = _random_state(rng, run)
        u = np.r_[rng.normal(0, 2e4, 4), rng.normal(0, 1, 4)]
        A, J = M.affine_terms(run.P, s)
        f = M.plant_derivative(run.P, s, u)
        h = 1e-6
        fp = M.plant_derivative(run.P, s + h * f, u)
        fm = M.plant_derivative(run.P, s - h * f, u)
        fd = np.r_[(fp - fm)[M.S_V:M.S_V + 3], (fp - fm)[M.S_WB:M.S_WB + 3]] / (2 * h)
        np.testing.assert_allclose(A + J @ u, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_hover_is_an_exact_fixed_point():
    """At the hover actuator state with p_d = 0, level, the closed loop's derivative is zero
    to rounding, and w_i = m g / (4 K_F) (issue 21)."""
    run = _run3d(overrides={"reference.centre": "0,0,0", "reference.cos_x": "0",
                            "reference.sin_y": "0"})
    w_h = 0.429 * 9.8 / (4 * 8.048e-6)
    np.testing.assert_allclose(run.s0[M.S_W:M.S_W + 4], w_h, rtol=1e-13)
    assert np.all(run.s0[M.S_W + 4:] == 0.0)
    ds, status = run.field(0.0, run.s0)
    assert status == 0
    scale = np.r_[np.ones(M.S_W), np.full(8, w_h)]  # rad^2/s^3 of w' next to w's size
    assert np.max(np.abs(ds) / scale) < 1e-12, ds


def test_raw_tilt_rotor_j_at_hover_is_not_called_singular():
    """J at hover has condition number ~2e6 (sigma_min ~4e-5) yet rank 6: pinv solves it with
    status ok; the planar det(B B^T) > 1e-12 tr^2 test would have called it singular."""
    run = _run3d()
    _, J = M.affine_terms(run.P, run.s0)
    sv = np.linalg.svd(J, compute_uv=False)
    assert 1e6 < sv[0] / sv[-1] < 5e6 and 1e-5 < sv[-1] < 1e-4
    JJ = J @ J.T
    assert np.linalg.det(JJ) / np.trace(JJ) ** 6 < 1e-12  # the old test's verdict
    nu = np.arange(1.0, 7.0)
    res = tiltalloc.allocate(J, nu, method="pinv")
    assert res.status == "ok"
    u_ref = np.linalg.pinv(J) @ nu  # both carry cond(J) eps relative to |u|: normwise
    assert np.linalg.norm(res.u - u_ref) <= 1e-9 * np.linalg.norm(u_ref)
    assert np.linalg.norm(J @ res.u - nu) <= 1e-9 * np.linalg.norm(nu)


def test_circle_error_follows_the_designed_error_dynamics():
    """e = p - p_d with e(0) = 0, e'(0) = (0, -1, 0), e''(0) = (1, 0, 0) under (s + 2)^3 is
    e(t) = (b t + c t^2) e^{-2t}, b = e'(0), c = (e''(0) + 4 b) / 2: |e(10)| = 4.44942e-7 m,
    matched to 1e-4 relative by the adaptive run (issue 21)."""
    b, c = np.array([0.0, -1.0, 0.0]), (np.array([1.0, 0.0, 0.0]) + 4 * np.array([0, -1, 0])) / 2
    e10 = np.linalg.norm((b * 10 + c * 100) * math.exp(-20))
    assert e10 == pytest.approx(4.44942e-7, rel=1e-5)
    res = tiltalloc.simulate("tiltrotor", "pinv", duration=10.0, overrides=TIGHT)
    assert res.ok, res.message
    assert res["err"][-1] == pytest.approx(e10, rel=1e-4)
    assert res["att_err"].max() < 1e-8


def _compare_with_reference(name: str, allocator: str, t_end: float) -> None:
    dt = 0.5 if t_end <= 10 else 1.0
    times = np.linspace(0.0, t_end, int(round(t_end / dt)) + 1)
    ref = REF.run_reference(name, allocator, t_end, times)
    res = tiltalloc.simulate(name, allocator, duration=t_end, overrides={**TIGHT, "sim.dt": dt})
    assert res.ok, res.message
    assert np.allclose(res.t, times)
    for group, cols in (("position", ("x", "y", "z")),
                        ("speeds", tuple(f"omega{i}" for i in range(1, 5))),
                        ("tilts", tuple(f"alpha{i}" for i in range(1, 5)))):
        a = np.column_stack([res[c] for c in cols])
        r = np.column_stack([ref[c] for c in cols])
        rel = np.linalg.norm(a - r, axis=1) / np.maximum(np.linalg.norm(r, axis=1), 1e-3)
        assert rel.max() < 1e-6, (group, rel)


@pytest.mark.parametrize("name", ["tiltrotor", "tiltrotor-wobble"])
def test_compiled_adaptive_run_agrees_with_scipy_at_10_s(name):
    """The compiled adaptive run against the independent solve_ivp (DOP853, rtol 1e-12)
    simulation at 10 s, actuator state included, to 1e-6 relative, on the circle and under
    the attitude wobble (issue 21)."""
    _compare_with_reference(name, "pinv", 10.0)


@pytest.mark.slow
def test_compiled_adaptive_run_agrees_with_scipy_at_100_s():
    """As above over 100 s on the circle (issue 21)."""
    _compare_with_reference("tiltrotor", "pinv", 100.0)


def test_stiffness_warning_for_fixed_step_ode3_past_the_limit():
    """ode3 at dt = 1e-3 from hover is past the stability limit of the fastest mode
    (~ -4e4 1/s): one warning line; not at dt = 2e-5, not adaptive, not planar (issue 21)."""
    over = {"sim.method": "ode3", "sim.dt": 1e-3}
    res = tiltalloc.simulate("tiltrotor", "pinv", duration=0.1, overrides=over)
    assert "stability limit" in res.message and "\n" not in res.message
    lam = float(re.search(r"lambda = (\S+) 1/s", res.message).group(1))
    assert -6e4 < lam < -2e4
    for o in ({"sim.method": "ode3", "sim.dt": 2e-5}, {}):
        assert "stability" not in tiltalloc.simulate("tiltrotor", "pinv", duration=0.01,
                                                     overrides=o).message
    for name in ("fl3", "fl4", "gait"):
        assert "stability" not in tiltalloc.simulate(name, duration=1.0).message


def _per_period(res, periods: int):
    """Null-space coordinates at t = k 2 pi (rows on the output grid)."""
    t = res.t
    idx = [int(np.argmin(np.abs(t - TWO_PI * k))) for k in range(periods + 1)]
    assert np.allclose(t[idx], TWO_PI * np.arange(periods + 1), atol=1e-9)
    ns = null_space_coordinates(res.omegas()[idx] ** 2, res.tilts()[idx])
    return ns["alternating_tilt"], ns["alternating_thrust"]


STARTS = ([0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, -0.1, 0.1])


def _drift(name, allocator, start, periods=8):
    res = tiltalloc.simulate(name, allocator, duration=TWO_PI * periods, overrides={
        "sim.dt": TWO_PI / 64, "initial.position": ",".join(map(str, start))})
    assert res.ok, res.message
    tilt, thrust = _per_period(res, periods)
    return np.diff(tilt[2:]), np.diff(thrust[2:])  # past the e^{-2t} transient


@pytest.mark.parametrize("start", STARTS)
def test_pinv_state_drift_depends_on_the_path(start):
    """pinv's null-space coordinates once per period, from several starts: on the level circle
    they settle onto a periodic orbit; on the rotated ellipse the alternating thrust drifts
    (steadily, one sign); under the wobble both alternating tilt and thrust drift (issue 21)."""
    d_tilt, d_thrust = _drift("tiltrotor", "pinv", start)
    assert np.abs(d_tilt).max() < 1e-7 and np.abs(d_thrust).max() < 1e-3
    d_tilt, d_thrust = _drift("tiltrotor-ellipse", "pinv", start)
    assert np.all(d_thrust < -5.0) and np.ptp(d_thrust) < 0.2 * abs(d_thrust.mean())
    assert np.abs(d_tilt).max() < 1e-4  # the tilt creeps, far slower
    d_tilt, d_thrust = _drift("tiltrotor-wobble", "pinv", start)
    assert np.all(d_thrust < -10.0) and np.all(d_tilt < -1e-3)


@pytest.mark.parametrize("name", ["tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble"])
def test_nullspace_removes_the_drift_on_every_path(name):
    """With the split-holding preference the per-period change of both coordinates vanishes
    (a periodic orbit) where pinv's drifts by >5 rad^2/s^2 and 1e-3 rad a period (issue 21)."""
    d_tilt, d_thrust = _drift(name, "nullspace", STARTS[0], periods=10)
    assert np.abs(d_tilt[-3:]).max() < 1e-6 and np.abs(d_thrust[-3:]).max() < 0.5


@pytest.mark.slow
def test_qp_stays_inside_omega_max_where_pinv_crosses_it():
    """omega_max just above what pinv reaches in the first 20 s of the ellipse: pinv crosses
    it within 2000 s (its drift), qp stays inside and keeps tracking (issue 21)."""
    early = tiltalloc.simulate("tiltrotor-ellipse", "pinv", duration=20.0)
    w_max = early.summary()["max_omega"] + 0.5
    over = {"limits.omega_max": w_max, "sim.dt": 0.05}
    p = tiltalloc.simulate("tiltrotor-ellipse", "pinv", duration=2000.0, overrides=over)
    assert p.ok and p.summary()["max_omega"] > w_max
    q = tiltalloc.simulate("tiltrotor-ellipse", "qp", duration=2000.0, overrides=over)
    assert q.ok, q.message
    assert q.summary()["max_omega"] <= w_max * (1 + 1e-9)
    tail = q.t > 1000.0
    assert q["err"][tail].max() < 1e-3
    assert q.summary()["at_bound"] > 0  # the bound was met and held, not avoided


def test_shen_feedforward_leaves_an_attitude_error_only_under_the_wobble():
    """feedforward = "shen" drops the gyroscopic derivative: zero when the body does not
    rotate (level circle), a model error when it does (the wobble) (issue 21)."""
    shen = {"controller.feedforward": "shen"}
    level = tiltalloc.simulate("tiltrotor", "pinv", duration=TWO_PI, overrides=shen)
    wob = tiltalloc.simulate("tiltrotor-wobble", "pinv", duration=TWO_PI, overrides=shen)
    exact = tiltalloc.simulate("tiltrotor-wobble", "pinv", duration=TWO_PI)
    assert level["att_err"].max() < 1e-9
    assert wob["att_err"].max() > 1e-4
    assert exact["att_err"].max() < 1e-7


PLAIN_QUAD = """
base = "tiltrotor"
name = "plain-quad"
""" + "".join(f"""
[[vehicle.rotor]]
position = [{x}, {y}, 0.0]
axis = [0.0, 0.0, 1.0]
spin = {s}
""" for x, y, s in ((0.1785, 0, -1), (0, 0.1785, 1), (-0.1785, 0, -1), (0, -0.1785, 1)))


def test_a_plain_quadrotor_is_refused_naming_the_rank(tmp_path, run_cli):
    """Four fixed vertical rotors cannot track 6 outputs: exit 2, one line with the rank and
    the directions it cannot produce (issue 21)."""
    f = tmp_path / "quad.toml"
    f.write_text(PLAIN_QUAD)
    with pytest.raises(ConfigError, match="rank 4"):
        load_scenario(str(f))
    rc, out, err = run_cli("simulate", f, "--duration", "1")
    assert rc == 2 and out == ""
    line = err.strip()
    assert "\n" not in line and "rank 4" in line and "force x" in line and "force y" in line


def _ring_of_tilting_rotors(n: int) -> str:
    """A scenario file: n rotors on a unit ring, each tilting about its arm, alternating
    spin, on the tilt-rotor base (unit input weights: the base's are for 8 inputs)."""
    return 'base = "tiltrotor"\nname = "x"\n[allocator]\nweights = [1.0]\n' + "".join(
        f"\n[[vehicle.rotor]]\nposition = [{math.cos(a):.6f}, {math.sin(a):.6f}, 0.0]\n"
        f"axis = [0.0, 0.0, 1.0]\nspin = {1 if i % 2 else -1}\n"
        f"tilt_axis = [{math.cos(a):.6f}, {math.sin(a):.6f}, 0.0]\n"
        for i, a in enumerate(np.arange(n) * 2 * math.pi / n))


def test_rotor_tables_replace_the_base_rotors(tmp_path):
    """A file's [[vehicle.rotor]] tables replace the base's, not append (issue 21)."""
    f = tmp_path / "six.toml"
    f.write_text(_ring_of_tilting_rotors(6))
    sc = load_scenario(str(f))
    geo = geometry_from_section(sc.data["vehicle"])
    assert geo.n_rotors == 6 and geo.n_inputs == 12


def test_simulate_writes_the_3d_columns_and_the_final_actuator_state(tmp_path, run_cli):
    """The CSV header is issue 21's 3-D order; --json holds the final actuator state."""
    csv, js = tmp_path / "r.csv", tmp_path / "r.json"
    rc, out, err = run_cli("simulate", "tiltrotor", "--duration", "1", "--csv", csv,
                           "--json", js)
    assert rc == 0, err
    assert csv.read_text().splitlines()[0].split(",") == COLUMNS
    import json

    summ = json.loads(js.read_text())["summary"]
    act = summ["final_actuator"]
    assert len(act["omega"]) == 4 and len(act["alpha"]) == 4
    assert summ["final_q1"] == pytest.approx(act["omega"][0] ** 2)  # design section 9's keys
    assert summ["final_q2"] == pytest.approx(act["omega"][1] ** 2)
    assert "attitude error" in out


def test_compare_runs_the_3d_loop_with_verdicts(run_cli):
    """compare on a 3-D scenario: every method tracks the level circle (issue 21)."""
    rc, out, err = run_cli("compare", "tiltrotor", "--allocators", "pinv,nullspace,qp",
                           "--duration", "20")
    assert rc == 0, err
    for name in ("pinv", "nullspace", "qp"):
        assert any(line.startswith(f"  {name}") and "tracks" in line
                   for line in out.splitlines()), out


def test_an_adaptive_step_that_gives_out_stops_the_run_saying_so():
    """Gains far too high: the error control drives the step below 1e-14 s; the run stops
    there, keeps its rows, and says it was the step, not a non-finite state (issue 21)."""
    res = tiltalloc.simulate("tiltrotor", "pinv", duration=1.0,
                             overrides={"controller.gains": "1e9,1e9,1e8"})
    assert res.status == "nonfinite" and len(res.data) >= 1
    assert "adaptive step fell below" in res.message
    assert np.all(np.isfinite(res.data))


@pytest.mark.parametrize("key", ["controller.gains", "controller.attitude_gains"])
def test_gains_that_are_not_hurwitz_are_refused_in_3d(key, run_cli):
    """(s^3 + 1 s^2 + 1 s + 8: k1 k2 < k3) makes the error grow whatever the allocator:
    exit 2, one line naming the key (issue 21)."""
    rc, out, err = run_cli("simulate", "tiltrotor", "--set", f"{key}=1,1,8")
    assert rc == 2 and key in err and err.count("\n") == 1


def test_a_geometry_with_more_inputs_than_the_allocators_take_is_refused(tmp_path):
    """12 tilting rotors are 24 inputs, past the 16 the allocators take: one line saying so
    (issue 21)."""
    f = tmp_path / "twelve.toml"
    f.write_text(_ring_of_tilting_rotors(12))
    with pytest.raises(ConfigError, match="24 inputs"):
        load_scenario(str(f))
