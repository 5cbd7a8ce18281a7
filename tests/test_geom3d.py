"""Issue 22, items 1 and 3: more rotor geometries, realism in 3-D, the rotor-loss study.

References are independent of the code under test: the geometry's wrench map in plain numpy
(:meth:`Geometry.wrench_map`, not the compiled model), closed-form hover states and the
steady offsets a constant disturbance or a mass error leave under the loop's gains.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltalloc
from tiltalloc.alloc.allocators.base import make_allocator
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.alloc.status import Status
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d.geometry import GRAVITY, geometry_from_section, rotation
from tiltalloc.alloc.tilt3d.simulate import Run3D

MASS, KF, KM, L = 0.429, 8.048e-6, 2.423e-7, 0.1785
INERTIA = np.diag([2.237568e-3, 2.985236e-3, 4.80374e-3])
HOLD = {"reference.centre": "0,0,0", "reference.cos_x": "0", "reference.sin_y": "0"}


def _run3d(name: str, allocator: str = "pinv", overrides=None) -> Run3D:
    sc = load_scenario(name)
    if overrides:
        sc = sc.with_overrides(overrides)
    return Run3D(sc, make_allocator(allocator, loop="fl3d"))


def _sim(name: str, allocator: str = "pinv", **overrides):
    sc = load_scenario(name).with_overrides(overrides)
    return tiltalloc.simulate(sc, allocator)


def _col(res, name: str) -> np.ndarray:
    return np.asarray(res[name])


def _j_reference(geo, s: np.ndarray) -> np.ndarray:
    """J = blkdiag(R / m, I^-1) x (the body wrench map), from the plain-numpy geometry."""
    w = s[M.S_W:M.S_W + geo.n_rotors]
    al = s[M.S_W + geo.n_rotors:]
    q = s[M.S_Q:M.S_Q + 4] / np.linalg.norm(s[M.S_Q:M.S_Q + 4])
    angle = 2 * math.atan2(np.linalg.norm(q[1:]), q[0])
    axis = q[1:] / np.linalg.norm(q[1:]) if np.linalg.norm(q[1:]) > 0 else np.array([0, 0, 1.0])
    R = rotation(axis, angle)
    W = geo.wrench_map(w, al)
    return np.r_[R @ W[:3] / geo.mass, np.linalg.solve(geo.inertia, W[3:])]


# --- hexa-tilted: fixed canted rotors, J square -----------------------------------------

def _hexa_states(run, n=6):
    rng = np.random.default_rng(11)
    for _ in range(n):
        s = run.s0.copy()
        s[M.S_P:M.S_P + 6] = rng.normal(0, 0.3, 6)
        q = np.r_[1.0, rng.normal(0, 0.2, 3)]
        s[M.S_Q:M.S_Q + 4] = q / np.linalg.norm(q)
        s[M.S_WB:M.S_WB + 3] = rng.normal(0, 0.3, 3)
        s[M.S_W:M.S_W + 6] *= rng.uniform(0.8, 1.2, 6)
        yield rng.uniform(0, 6), s


def test_hexa_tilted_geometry_is_the_stated_one():
    """Six arms 60 deg apart, canted +-35 deg alternately about the arm, hover w_i =
    m g / (6 K_F cos 35 deg) each, J square and of rank 6 (numpy wrench map)."""
    sc = load_scenario("hexa-tilted")
    geo = geometry_from_section(sc.data["vehicle"])
    assert geo.n_rotors == 6 and geo.n_tilts == 0 and geo.n_inputs == 6
    for i, r in enumerate(geo.rotors):
        psi = i * math.pi / 3
        arm = np.array([math.cos(psi), math.sin(psi), 0.0])
        np.testing.assert_allclose(r.position, L * arm, atol=1e-15)
        n = np.asarray(r.axis)
        assert math.isclose(n @ arm, 0.0, abs_tol=1e-15)  # canted about the arm
        cant = math.atan2(n @ np.cross(arm, [0, 0, 1.0]), n[2])  # n = Rot(arm, cant) e_z
        assert math.isclose(cant, (-1) ** i * math.radians(35), rel_tol=1e-12)
    w_h = MASS * GRAVITY / (6 * KF * math.cos(math.radians(35)))
    np.testing.assert_allclose(geo.hover(), w_h, rtol=1e-12)
    J = _j_reference(geo, M.hover_state(geo))
    sv = np.linalg.svd(J, compute_uv=False)
    assert J.shape == (6, 6) and sv[-1] > 1e-8 * sv[0]


def test_hexa_tilted_every_allocator_gives_the_same_u():
    """No redundancy: pinv, wpinv, nullspace, rpi and qp give one u (qp up to its
    regularisation's bias), to 1e-4 relative, and it solves J u = nu - A with the numpy
    J (the unique solution)."""
    runs = {a: _run3d("hexa-tilted", a) for a in ("pinv", "wpinv", "nullspace", "rpi", "qp")}
    geo = runs["pinv"].geometry
    for t, s in _hexa_states(runs["pinv"]):
        us = {}
        for a, run in runs.items():
            ds, st = run.field(t, s)
            assert st <= 1, (a, st)
            us[a] = ds[M.S_W:M.S_W + 6]
        ref = us["pinv"]
        for a, u in us.items():
            assert np.linalg.norm(u - ref) <= 1e-4 * np.linalg.norm(ref), (a, u, ref)
        A, J = M.affine_terms(runs["pinv"].P, s)
        np.testing.assert_allclose(J, _j_reference(geo, s), rtol=1e-10,
                                   atol=1e-12 * np.abs(J).max())


@pytest.mark.parametrize("allocator", ["pinv", "qp"])
def test_hexa_tilted_tracks_the_circle_level(allocator):
    """The loop tracks the circle with the attitude level (a fully actuated vehicle)."""
    res = _sim("hexa-tilted", allocator, **{"sim.duration": 10.0})
    assert res.ok, res.message
    t = _col(res, "t")
    late = t > 8.0
    assert np.max(_col(res, "err")[late]) < 1e-4
    assert np.max(_col(res, "att_err")) < 1e-3


# --- omni-hex: six rotors tilting about their arms ---------------------------------------

def test_omni_hex_hover_is_a_fixed_point():
    """At w_i = m g / (6 K_F), alpha = 0, level, p_d = 0: the closed loop's derivative is
    zero to rounding, with pinv and with nullspace."""
    for a in ("pinv", "nullspace"):
        run = _run3d("omni-hex", a, HOLD)
        assert run.n == 12
        w_h = MASS * GRAVITY / (6 * KF)
        np.testing.assert_allclose(run.s0[M.S_W:M.S_W + 6], w_h, rtol=1e-13)
        assert np.all(run.s0[M.S_W + 6:] == 0.0)
        ds, st = run.field(0.0, run.s0)
        assert st == 0
        scale = np.r_[np.ones(M.S_W), np.full(6, w_h), np.ones(6)]
        assert np.max(np.abs(ds) / scale) < 1e-12, ds


@pytest.mark.parametrize("allocator", ["nullspace", "wpinv", "qp"])
def test_omni_hex_tracks_the_circle(allocator):
    """With w' weighed by 1 / w_hover (wpinv, qp; nullspace's minimum norm is weighted the
    same way) the loop tracks: the error is the designed (s + 2)^3 decay's."""
    res = _sim("omni-hex", allocator, **{"sim.duration": 10.0})
    assert res.ok, res.message
    late = _col(res, "t") > 8.0
    assert np.max(_col(res, "err")[late]) < 1e-4
    assert np.max(_col(res, "att_err")) < 1e-3


def _fastest_mode(run, s):
    """The closed loop's eigenvalue of most negative real part at (0, s), and its
    eigenvector, by central differences of the compiled field."""
    ns = len(s)
    jac = np.zeros((ns, ns))
    for j in range(ns):
        h = 1e-7 * max(abs(s[j]), 1.0)
        sp, sm = s.copy(), s.copy()
        sp[j] += h
        sm[j] -= h
        jac[:, j] = (run.field(0.0, sp)[0] - run.field(0.0, sm)[0]) / (2 * h)
    lam, vec = np.linalg.eig(jac)
    i = int(np.argmin(lam.real))
    return lam[i], vec[:, i].real / np.abs(vec[:, i].real).max()


def test_omni_hex_pinv_is_stiff_along_the_alternating_tilt():
    """What we found instead of pinv tracking: pinv's minimum norm in raw units (w' in
    rad^2/s^3 next to alpha' in rad/s) makes the alternating tilt (1, -1, 1, -1, 1, -1), a
    null-space direction at hover, a fast stable mode whose rate grows in proportion to the
    rotors' lateral tilt: ~ -1e10 a 1/s at a tilt a (-1, -1, 0, 1, 1, 0), the pattern the
    circle's start asks for, so after a millisecond of the circle the adaptive step is
    below 1e-8 s and a 10 s run is out of reach of an explicit integrator.  wpinv, the same
    minimum norm with w' weighed by 1 / w_hover, has no such mode (its fastest is the
    loop's own, ~ -4 1/s)."""
    pinv, wpinv = _run3d("omni-hex", "pinv"), _run3d("omni-hex", "wpinv")
    rates = []
    for a in (1e-4, 1e-3):
        s = pinv.s0.copy()
        s[M.S_W + 6:] = a * np.array([-1, -1, 0, 1, 1, 0.0])
        lam, v = _fastest_mode(pinv, s)
        assert abs(lam.imag) < 1e-6 * abs(lam.real)
        np.testing.assert_allclose(v[M.S_W + 6:], v[M.S_W + 6] * np.array([1, -1, 1, -1, 1, -1.0]),
                                   atol=1e-6)
        assert np.max(np.abs(v[:M.S_W + 6])) < 1e-6
        rates.append(lam.real)
        lam_w, _ = _fastest_mode(wpinv, s)
        assert -10.0 < lam_w.real < 0.0
    assert rates[1] < -1e6 and 9.0 < rates[1] / rates[0] < 11.0


def test_omni_hex_pinv_stops_at_the_step_budget_instead_of_crawling():
    """The mode above, met by a run: within a few milliseconds of the circle the adaptive
    integrator needs more than ``sim.max_steps`` steps for one output interval, and the run
    stops there saying so, its rows kept, instead of crawling on (without the budget a
    1 s run took 511 s of wall time, with the steps near 1e-9 s)."""
    res = tiltalloc.simulate("omni-hex", "pinv", duration=1.0)
    assert res.status == "nonfinite", res.message
    assert "took more than 10000 steps in one output interval" in res.message
    assert float(res.message.split("t = ")[1].split(" s")[0]) < 0.1
    assert len(res.data) >= 1 and np.all(np.isfinite(res.data))


# --- rotor tables of a file's own, and the rank check ------------------------------------

X_QUAD = 'base = "tiltrotor"\nname = "x-quad"\n[allocator]\nweights = [1.0]\n' + "".join(
    f"\n[[vehicle.rotor]]\nposition = [{L * math.cos(a)!r}, {L * math.sin(a)!r}, 0.0]\n"
    f"axis = [0.0, 0.0, 1.0]\nspin = {s}\n"
    f"tilt_axis = [{math.cos(a)!r}, {math.sin(a)!r}, 0.0]\n"
    for a, s in zip(np.pi / 4 + np.arange(4) * np.pi / 2, (-1, 1, -1, 1), strict=True))


def test_a_file_with_its_own_rotors_inherits_the_rest_and_tracks(tmp_path):
    """An X-layout tilt-rotor given as rotor tables on base = "tiltrotor": the rotors are the
    file's, mass, inertia, K_F, gains and path the base's, and it tracks."""
    f = tmp_path / "x-quad.toml"
    f.write_text(X_QUAD)
    sc = load_scenario(str(f))
    geo = geometry_from_section(sc.data["vehicle"])
    assert geo.n_rotors == 4 and geo.n_inputs == 8
    np.testing.assert_allclose(geo.rotors[0].position, L * np.r_[1, 1, 0] / math.sqrt(2))
    assert geo.mass == MASS and sc.get("controller.gains") == [6.0, 12.0, 8.0]
    np.testing.assert_allclose(geo.hover(), MASS * GRAVITY / (4 * KF), rtol=1e-12)
    res = tiltalloc.simulate(sc.with_overrides({"sim.duration": 10.0}), "pinv")
    assert res.ok, res.message
    assert np.max(_col(res, "err")[_col(res, "t") > 8.0]) < 1e-4


ALL_TILT_X = 'base = "tiltrotor"\nname = "all-x"\n[allocator]\nweights = [1.0]\n' + "".join(
    f"\n[[vehicle.rotor]]\nposition = [{x}, {y}, 0.0]\naxis = [0.0, 0.0, 1.0]\nspin = {s}\n"
    "tilt_axis = [1.0, 0.0, 0.0]\n"
    for x, y, s in ((L, 0, -1), (0, L, 1), (-L, 0, -1), (0, -L, 1)))


def test_a_geometry_that_cannot_reach_rank_6_is_refused_naming_the_direction(tmp_path,
                                                                              run_cli):
    """Four rotors all tilting about body x keep every thrust in the y-z plane: rank 5, and
    the line names force x as the direction it cannot produce (exit 2, one line)."""
    f = tmp_path / "allx.toml"
    f.write_text(ALL_TILT_X)
    with pytest.raises(ConfigError, match=r"rank 5 at most.*cannot produce -?force x$"):
        load_scenario(str(f))
    rc, out, err = run_cli("simulate", f, "--duration", "1")
    assert rc == 2 and out == "" and "\n" not in err.strip() and "force x" in err


# --- realism in 3-D ----------------------------------------------------------------------

K1_OVER_K3 = 6.0 / 8.0  # the gains' k1 / k3 (and c1 / c3): the steady offsets below


def _final(res, name):
    return float(_col(res, name)[-1])


def test_a_plant_equal_to_the_model_agrees_with_the_plain_run():
    """plant.mass = vehicle.mass turns the realism run on with nothing changed: it agrees
    with the plain run to the integration tolerance (it only recomputes the first stage of
    each output step where the plain run reuses the last)."""
    run = _run3d("tiltrotor", "pinv", {"plant.mass": MASS})
    assert run.real is not None and _run3d("tiltrotor").real is None
    a = _sim("tiltrotor", "pinv", **{"sim.duration": 5.0})
    b = _sim("tiltrotor", "pinv", **{"sim.duration": 5.0, "plant.mass": MASS})
    assert a.ok and b.ok and len(a.data) == len(b.data)
    for c in ("x", "y", "z", "vx", "vy", "vz", "omega1", "alpha3"):
        np.testing.assert_allclose(_col(b, c), _col(a, c), rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("lag", [0.0, 0.02])
def test_a_heavier_plant_hovers_below_the_reference_by_the_gains_offset(lag):
    """Plant 5 % heavier than the model, holding p_d = 0: at rest the model's acceleration is
    g (m_p / m - 1), so 0 = -k1 a - k3 z gives z = -(k1 / k3) g (m_p / m - 1) = -0.3675 m;
    a motor lag changes the transient, not that state.  (wpinv: pinv's raw-unit minimum
    norm turns stiff when the loop asks for vertical jerk with the rotors tilted.)"""
    res = _sim("tiltrotor", "wpinv", **HOLD, **{"sim.duration": 20.0,
                                                "plant.mass": 1.05 * MASS,
                                                "motor.time_constant": lag})
    assert res.ok, res.message
    z_ref = -K1_OVER_K3 * GRAVITY * 0.05
    assert math.isclose(_final(res, "z"), z_ref, rel_tol=1e-5)
    assert abs(_final(res, "x")) < 1e-9 and abs(_final(res, "y")) < 1e-9


def test_a_thrust_coefficient_error_leaves_the_gains_offset():
    """The plant's K_F 5 % above the model's: at rest the model's acceleration is
    g (1 / 1.05 - 1), so z = -(k1 / k3) g (1 / 1.05 - 1) = +0.35 m."""
    res = _sim("tiltrotor", "wpinv", **HOLD, **{"sim.duration": 20.0,
                                                "plant.k_f": [1.05 * KF]})
    assert res.ok, res.message
    assert math.isclose(_final(res, "z"), -K1_OVER_K3 * GRAVITY * (1 / 1.05 - 1),
                        rel_tol=1e-5)


@pytest.mark.parametrize("method, dt", [("adaptive", 0.01), ("ode3", 0.001)])
def test_a_constant_force_and_torque_leave_the_gains_offsets(method, dt):
    """0.1 N along world x and 1e-4 N m about body z, holding p_d = 0, level: at rest
    x = (k1 / k3) F / m = 0.1748 m and sin(yaw) = (c1 / c3) tau / I_z (e_R = -sin(yaw) e_z),
    I_z the model's: a plant twice as inertial changes the transient, not the offset.  With
    the adaptive integrator and with fixed-step ode3."""
    res = _sim("tiltrotor", "wpinv", **HOLD, **{"sim.duration": 20.0, "sim.method": method,
                                                "sim.dt": dt, "disturbance.force": "0.1,0,0",
                                                "disturbance.torque": "0,0,1e-4",
                                                "plant.inertia": list(2 * np.diag(INERTIA))})
    assert res.ok, res.message
    assert math.isclose(_final(res, "x"), K1_OVER_K3 * 0.1 / MASS, rel_tol=1e-5)
    assert math.isclose(math.sin(_final(res, "yaw")), K1_OVER_K3 * 1e-4 / INERTIA[2, 2],
                        rel_tol=1e-5)
    assert abs(_final(res, "y")) < 1e-8 and abs(_final(res, "z")) < 1e-8


def test_a_fast_motor_lag_is_close_to_none_and_not_equal():
    """A 0.1 ms lag moves the circle run by little (the realised speed trails the commanded
    one by tau omega'), but it does move it: the motor states are in the loop."""
    a = _sim("tiltrotor", "pinv", **{"sim.duration": 5.0})
    b = _sim("tiltrotor", "pinv", **{"sim.duration": 5.0, "motor.time_constant": 1e-4})
    assert b.ok, b.message
    d = np.max(np.abs(_col(b, "x") - _col(a, "x")))
    assert 0.0 < d < 1e-3


def test_a_sampled_delayed_controller_holds_its_output_between_samples():
    """controller.rate = 100 Hz at sim.dt = 5 ms: the recorded inputs change every second row
    only; delay = 2 samples: the first output is held for the first three samples; and the
    loop still tracks."""
    res = _sim("tiltrotor", "pinv", **{"sim.duration": 10.0, "sim.dt": 0.005,
                                       "controller.rate": 100.0, "controller.delay": 2})
    assert res.ok, res.message
    u = np.column_stack([_col(res, f"dw{i}") for i in range(1, 5)]
                        + [_col(res, f"dalpha{i}") for i in range(1, 5)])[:-1]
    assert np.array_equal(u[0::2], u[1::2])  # held between sample instants
    samples = u[0::2]
    assert np.all(samples[:3] == samples[0])  # the first output, delayed by two samples
    assert np.all(np.any(samples[3:] != samples[2:-1], axis=1))  # then a new one each
    assert np.max(_col(res, "err")[_col(res, "t") > 8.0]) < 1e-2


def test_noise_is_seeded():
    """The same seed gives the same run bit for bit, another seed another run."""
    ov = {"sim.duration": 2.0, "noise.position": 1e-3, "noise.velocity": 1e-3,
          "noise.omega": 0.5, "noise.tilt": 1e-3}
    a = _sim("tiltrotor", "wpinv", **ov, **{"noise.seed": 1})
    b = _sim("tiltrotor", "wpinv", **ov, **{"noise.seed": 1})
    c = _sim("tiltrotor", "wpinv", **ov, **{"noise.seed": 2})
    assert a.ok and np.array_equal(a.data, b.data) and not np.array_equal(a.data, c.data)
    assert np.max(_col(a, "err")) < 0.5


def test_a_half_lost_rotor_is_tracked_once_detected_and_not_before():
    """Rotor 4 at half thrust from 2 s: detected at once, the controller's model scales it
    and the loop tracks the circle (J keeps rank 6); never detected, the model's thrust
    and torque are wrong by a rotor's half, the vehicle leaves the circle (metres) and the
    run stops singular (measured: at 6.5 s)."""
    ov = {"sim.duration": 15.0, "fault.time": 2.0, "fault.propeller": 4,
          "fault.effectiveness": 0.5}
    seen = _sim("tiltrotor", "pinv", **ov)
    unseen = _sim("tiltrotor", "pinv", **ov, **{"fault.detection_delay": "inf"})
    assert seen.ok, seen.message
    assert np.max(_col(seen, "err")[_col(seen, "t") > 12.0]) < 1e-4
    assert np.max(_col(unseen, "err")) > 0.5
    assert unseen.status == Status.SINGULAR and _final(unseen, "t") > 2.0


def test_a_stuck_rotor_holds_its_speed_and_tilt():
    """fault.kind = stuck: from the fault on, rotor 2's recorded omega and alpha are the
    values it had then."""
    res = _sim("tiltrotor", "qp", **{"sim.duration": 4.0, "fault.time": 2.0,
                                     "fault.propeller": 2, "fault.kind": "stuck"})
    t = _col(res, "t")
    after = t >= 2.0
    for c in ("omega2", "alpha2"):
        v = _col(res, c)[after]
        assert np.all(v == v[0])
        assert not np.all(_col(res, c)[t < 2.0] == v[0])


@pytest.mark.parametrize("override, words", [
    ({"fault.propeller": 5}, "fault.propeller=5 is not valid: expected a rotor 1..4"),
    ({"plant.k_f": "1e-5,1e-5"}, "plant.k_f has 2 numbers: expected 1 or 4"),
    ({"controller.rate": 30.0}, "must be a whole multiple of sim.dt"),
    ({"controller.delay": 1}, "needs a sampled controller"),
])
def test_bad_realism_input_is_one_line(override, words):
    with pytest.raises(ConfigError, match=words.replace(".", r"\.")):
        load_scenario("tiltrotor").with_overrides(override)


# --- the rotor-loss study ----------------------------------------------------------------

def _three_rotor_geometry():
    geo = geometry_from_section(load_scenario("tiltrotor").data["vehicle"])
    from tiltalloc.alloc.tilt3d.geometry import Geometry
    return Geometry(geo.mass, geo.inertia, geo.rotors[:3])  # rotor 4 (at -y) lost


def test_rotor_loss_qp_does_not_track_the_tiltrotor_circle_on_three_rotors():
    """No: ``qp``, knowing that rotor 4 is lost, does not track the circle on rotors 1-3.

    Why.  Without rotor 4, J is 6 x 6 and of rank 6 at a generic state, but rotors 1 and 3
    sit on the body x axis and tilt about it, so their thrust stays in the body y-z plane:
    body force x and torque x come from rotor 2 alone, F_x = K_F w2 sin a2 and
    tau_x = w2 (L K_F cos a2 - K_M sin a2).  Level and at rest (hover) both vanish only with
    w2 = 0, and then rotor 2's tilt column (w2 d u / d a2) vanishes too: J has rank 5 at
    every level hover.  The yaw balance: rotors 1 and 3 spin the same way, so their drag
    torque 2 K_M w is cancelled only by the couple of their tilted thrusts, a1 = a3 =
    atan(K_M / (L K_F)) = 9.57 deg, w1 = w3 = m g / (2 K_F cos a1) (omega 514.7 rad/s).
    On the circle the level body needs F_x = m (-cos t): with tau_x = 0, a2 sits at
    atan(L K_F / K_M) = 80.4 deg (F_x > 0) or 260.4 deg (F_x < 0), and each reversal of F_x,
    twice a period, flips a2 by 180 deg through w2 = 0, the rank-5 set.  ``qp`` honours
    w' >= -gamma w (omega >= omega_min = 0), which cannot bring w2 to 0 in finite time, so
    the bound binds at every reversal and the error stays at centimetres (measured: 2 to
    10 cm over 20-25 s, against < 1e-6 m without the fault).  (``pinv``, which ignores the
    bound, flips a2 through w2 ~ 0 and tracks until a crossing lands within rank_tol of
    rank 5: it stops ``singular``.)  Holding p_d = 0 instead, ``qp`` settles on that
    3-rotor hover."""
    geo = _three_rotor_geometry()
    rng = np.random.default_rng(7)
    for _ in range(5):  # F_x and tau_x rows: only rotor 2's columns (w2, a2: columns 1, 4)
        w = geo.hover_or_ones() * rng.uniform(0.5, 1.5, 3)
        W = geo.wrench_map(w, rng.uniform(-1, 1, 3))
        assert np.linalg.matrix_rank(W / np.abs(W).max(axis=1, keepdims=True)) == 6
        assert np.all(W[[0, 3]][:, [0, 2, 3, 5]] == 0.0)
    a = math.atan(KM / (L * KF))
    w = MASS * GRAVITY / (2 * KF * math.cos(a))
    ws = np.array([w, 0.0, w])
    for a2 in (0.3, -2.0):  # w2 = 0: rotor 2's tilt is free, and powerless
        W = geo.wrench_map(ws, np.array([a, a2, a]))
        np.testing.assert_allclose(W[:, :3] @ ws, [0, 0, MASS * GRAVITY, 0, 0, 0],
                                   atol=1e-12 * MASS * GRAVITY)  # an equilibrium, level
        W = W * np.r_[w, w, w, 1, 1, 1]  # w' per w, alpha' per rad: columns alike
        sv = np.linalg.svd(W / np.abs(W).max(axis=1, keepdims=True), compute_uv=False)
        assert sv[-1] < 1e-14 * sv[0] and sv[-2] > 0.1 * sv[0]  # rank 5 there

    ov = {"fault.time": 5.0, "fault.propeller": 4, "fault.effectiveness": 0.0}
    circle = _sim("tiltrotor", "qp", **ov, **{"sim.duration": 25.0})
    healthy = _sim("tiltrotor", "qp", **{"sim.duration": 25.0})
    late = _col(circle, "t") > 20.0
    assert circle.ok and healthy.ok
    assert np.max(_col(healthy, "err")[late]) < 1e-6
    assert np.max(_col(circle, "err")[late]) > 1e-2  # does not track
    assert circle.counters["at_bound"] > 0

    hold = _sim("tiltrotor", "qp", **ov, **HOLD, **{"sim.duration": 20.0})
    assert hold.ok and _final(hold, "err") < 1e-3
    om = [_final(hold, f"omega{i}") for i in (1, 2, 3)]
    np.testing.assert_allclose([om[0], om[2]], math.sqrt(w), rtol=1e-5)
    assert abs(om[1]) < 1.0
    tilt = np.remainder(np.array([_final(hold, "alpha1"), _final(hold, "alpha3")]) + np.pi,
                        2 * np.pi) - np.pi
    np.testing.assert_allclose(tilt, a, rtol=1e-4)
