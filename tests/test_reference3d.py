"""Self-checks of the independent 3-D reference (tests/reference3d.py), issue 21.

The reference is what the compiled tilt-rotor loop is compared against, so it is checked
here against sources that are not itself: Shen & Tsuchiya's controller matrices (a
transcription, tests/data/tiltrotor_simulator/), finite differences of its own dynamics,
the analytic error dynamics of the feedback-linearised loop, and a second integrator.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import reference3d as ref  # tests/ is on sys.path (pytest's rootdir import)
from scipy.spatial.transform import Rotation

_SHEN = Path(__file__).parent / "data" / "tiltrotor_simulator" / "shen_controller.py"
_spec = importlib.util.spec_from_file_location("shen_controller", _SHEN)
shen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shen)

GEOM = ref.tiltrotor()
W_HOVER = 0.429 * 9.8 / (4 * 8.048e-6)
#: the simulator's omega are signed squares omega|omega|; the reference's w = omega^2 >= 0
SIGN = np.array([-1.0, 1.0, -1.0, 1.0])
HOVER_REF = ref.Path(np.zeros(3), np.zeros(3), np.zeros(3))


def _states(n, seed):
    """Random states away from hover: attitude, body rate, w in [0.3, 1.7] w_h, |alpha| < 1."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        yield (Rotation.random(random_state=seed * 1000 + k).as_matrix(), rng.normal(size=3) * 2,
               W_HOVER * rng.uniform(0.3, 1.7, 4), rng.uniform(-1, 1, 4), rng.normal(size=8))


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b))


def _e_analytic(t):
    """e = p - p_d of (D + 2)^3 e = 0 with e(0) = 0, e'(0) = (0, -1, 0), e''(0) = (1, 0, 0):
    e = (b t + c t^2) e^{-2t} per axis, b = e'(0), c = (e''(0) + 4 b) / 2."""
    b = np.array([0.0, -1.0, 0.0])
    c = (np.array([1.0, 0.0, 0.0]) + 4 * b) / 2
    t = np.asarray(t, float)[..., None]
    return (b * t + c * t**2) * np.exp(-2 * t)


# --- the model against the simulator's controller -------------------------------------------

def test_parameters_are_the_simulators():
    P = shen.PARAMETERS
    assert GEOM.mass == P["m"] and np.array_equal(GEOM.inertia, P["IB"])
    assert np.allclose(np.linalg.norm(GEOM.r, axis=1), P["L"], rtol=0, atol=1e-15)
    assert np.all(GEOM.kf == P["Kf"]) and np.all(GEOM.km == P["Km"])
    # the simulator's initial speeds carry the spin signs: rotors 1, 3 < 0, 2, 4 > 0
    assert np.array_equal(np.sign(P["initial_angular_vel"]), SIGN) and np.array_equal(GEOM.s,
                                                                                       SIGN)


def test_wrench_is_the_simulators_F_and_tau():
    P = shen.PARAMETERS
    for _, _, w, alpha, _ in _states(50, 1):
        F, tau = ref.wrench(GEOM, w, alpha)
        omega = SIGN * w
        assert _rel(F, shen.F(alpha, P["Kf"]) @ omega) < 1e-12
        assert _rel(tau, shen.tau(alpha, P["L"], P["Kf"], P["Km"]) @ omega) < 1e-12


def test_decoupling_matrix_and_drift_term_are_the_simulators():
    """J = ToBeInversed with the w columns' sign flipped by the spin (w = s omega|omega|), and
    A's position rows = ToBeMinused with dWRB = R [w_B]x; Shen's attitude rows are zero while
    the full A's (the gyroscopic derivative) are not."""
    P = shen.PARAMETERS
    D = np.diag(np.concatenate([SIGN, np.ones(4)]))
    for R, wB, w, alpha, _ in _states(30, 2):
        A, J = ref.affine(GEOM, R, wB, w, alpha)
        As, Js = ref.affine(GEOM, R, wB, w, alpha, feedforward="shen")
        B = shen.to_be_inversed(R, P["m"], P["IB"], P["L"], P["Kf"], P["Km"], alpha, SIGN * w)
        M = shen.to_be_minused(R @ ref._hat(wB), P["m"], P["Kf"], alpha, SIGN * w)
        assert _rel(J, B @ D) < 1e-12 and np.array_equal(J, Js)
        assert _rel(A[:3], M[:3]) < 1e-12 and np.array_equal(As[:3], A[:3])
        assert np.all(As[3:] == 0) and np.linalg.norm(A[3:]) > 1e-3 * np.linalg.norm(A[:3])
        # pinv in the reference's units = the simulator's pinv, mapped by the same signs
        b = np.random.default_rng(7).normal(size=6)
        assert _rel(np.linalg.pinv(J) @ b, D @ np.linalg.pinv(B) @ b) < 1e-9


def test_shen_allocation_step_matches_the_reference_loop():
    """The simulator's result = pinv(ToBeInversed) ([dddpr; ddwBr] - ToBeMinused) is the
    reference's pinv allocation with the feedforward='shen' A, given the same nu."""
    P = shen.PARAMETERS
    cfg = ref.LoopConfig(GEOM, ref.path("tiltrotor-wobble"), "pinv", feedforward="shen")
    for k, (R, wB, w, alpha, _) in enumerate(_states(10, 3)):
        y = np.concatenate([[0.1, -0.2, 0.3, 0.5, 0.1, -0.4], Rotation.from_matrix(R)
                            .as_quat(scalar_first=True), wB, w, alpha])
        u, nu, _, _, _, _ = ref.control(cfg, 0.3 * k, y)
        res = shen.allocate(R, R @ ref._hat(wB), P["m"], P["IB"], P["L"], P["Kf"], P["Km"],
                            alpha, SIGN * w, nu[:3], nu[3:])
        assert _rel(u, np.concatenate([SIGN, np.ones(4)]) * res) < 1e-9


# --- A and J against finite differences ------------------------------------------------------

def _fd_jerk(geom, R, wB, w, alpha, u, h):
    """(p''', w_B'') by central differences of (v', w_B') along the flow x' = (R [w_B]x,
    w_B', u), the attitude stepped geometrically (R exp(+-h [w_B]x))."""
    _, wBdot = ref.accelerations(geom, R, wB, w, alpha)
    n = geom.n_rotors
    out = []
    for sgn in (1, -1):
        Rh = R @ Rotation.from_rotvec(sgn * h * wB).as_matrix()
        out.append(np.concatenate(ref.accelerations(geom, Rh, wB + sgn * h * wBdot,
                                                    w + sgn * h * u[:n], alpha + sgn * h * u[n:])))
    return (out[0] - out[1]) / (2 * h)


def test_affine_form_against_finite_differences():
    for R, wB, w, alpha, u in _states(30, 4):
        u = u * np.concatenate([np.full(4, 1e4), np.ones(4)])   # w' ~ 1e4 rad^2/s^3, alpha' ~ 1
        A, J = ref.affine(GEOM, R, wB, w, alpha)
        fd = _fd_jerk(GEOM, R, wB, w, alpha, u, 1e-5)
        assert _rel(A + J @ u, fd) < 1e-7
        # each column alone, and A alone (u = 0): nothing cancels between them
        assert _rel(A, _fd_jerk(GEOM, R, wB, w, alpha, np.zeros(8), 1e-5)) < 1e-7
        for j in range(8):
            e = np.zeros(8)
            e[j] = 1e6 if j < 4 else 1.0      # J's w' columns are ~1e-5: lift them above A
            assert _rel(J[:, j] * e[j], _fd_jerk(GEOM, R, wB, w, alpha, e, 1e-5) - A) < 1e-6


def test_generic_rotor_list():
    """A geometry with a fixed and a tilted rotor: the rotor-list form handles tilt_axis=None
    (thrust along its axis whatever the tilt inputs), and 4 fixed vertical rotors give a J of
    rank 4 (the plain quadrotor, which the loop must refuse)."""
    rot = [ref.Rotor((0.2, 0, 0), (0, 0, 1), 1, None, 1e-5, 2e-7),
           ref.Rotor((0, 0.2, 0), (0, 0, 1), -1, (0, 1, 0), 1e-5, 2e-7)]
    g = ref.Geometry(1.0, np.eye(3) * 1e-2, tuple(rot))
    assert g.n_inputs == 3
    F, tau = ref.wrench(g, [1e5, 0.0], [0.7])
    assert np.allclose(F, [0, 0, 1.0], rtol=0, atol=1e-15)
    assert np.allclose(tau, np.cross([0.2, 0, 0], [0, 0, 1.0]) - 2e-2 * np.array([0, 0, 1.0]))
    F, _ = ref.wrench(g, [0.0, 1e5], [0.7])
    assert np.allclose(F, [np.sin(0.7), 0, np.cos(0.7)])
    arms = [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0)]
    quad = ref.Geometry(0.5, np.diag([3e-3, 3e-3, 5e-3]), tuple(
        ref.Rotor(tuple(0.2 * np.array(a)), (0, 0, 1), s, None, 8e-6, 2e-7)
        for a, s in zip(arms, (-1, 1, -1, 1), strict=True)))
    w = ref.hover_w(quad)
    _, J = ref.affine(quad, np.eye(3), np.zeros(3), w, np.zeros(0))
    sv = np.linalg.svd(J, compute_uv=False)
    assert J.shape == (6, 4) and np.sum(sv > 1e-9 * sv[0]) == 4


# --- the references ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(ref.PATHS))
def test_reference_derivatives(name):
    p = ref.path(name)
    h = 1e-4
    for t in np.linspace(0.1, 6.0, 7):
        P = p.position(t)
        dP = (p.position(t + h) - p.position(t - h)) / (2 * h)
        assert np.allclose(dP[:3], P[1:], rtol=0, atol=1e-7)
        Rd, wd, dwd, ddwd = p.attitude(t)
        assert np.allclose(Rd.T @ Rd, np.eye(3), atol=1e-14)
        dR = (p.attitude(t + h)[0] - p.attitude(t - h)[0]) / (2 * h)
        assert np.allclose(Rd.T @ dR, ref._hat(wd), atol=1e-7)
        a1, a2 = p.attitude(t + h), p.attitude(t - h)
        assert np.allclose((a1[1] - a2[1]) / (2 * h), dwd, atol=1e-7)
        assert np.allclose((a1[2] - a2[2]) / (2 * h), ddwd, atol=1e-7)
    assert np.allclose(p.position(0.0)[0], 0, atol=1e-15)    # every path starts at the origin


def test_reference_shapes():
    t = np.linspace(0, 2 * np.pi, 200)
    circ = np.array([ref.path("tiltrotor").position(s)[0] for s in t])
    assert np.allclose(np.linalg.norm(circ - [-1, 0, 0], axis=1), 1.0)
    ell = np.array([ref.path("tiltrotor-ellipse").position(s)[0] for s in t])
    body = (ref._rz(-30) @ (ell - ref._rz(30) @ [-1, 0, 0]).T).T      # back to the ellipse axes
    assert np.allclose(body[:, 0] ** 2 + (body[:, 1] / 0.5) ** 2, 1.0) and np.allclose(ell[:, 2], 0)
    wob = ref.path("tiltrotor-wobble")
    Rd = wob.attitude(np.pi / 2)[0]                                     # phi = 0.3
    assert np.isclose(np.arccos((np.trace(Rd) - 1) / 2), 0.3)
    assert np.allclose(Rd @ np.ones(3), np.ones(3))


# --- the closed loop ---------------------------------------------------------------------------

def test_hover_is_an_exact_fixed_point():
    y = ref.hover_state(GEOM)
    assert np.array_equal(y[13:17], np.full(4, W_HOVER))
    for alloc in ("pinv", "nullspace"):
        cfg = ref.LoopConfig(GEOM, HOVER_REF, alloc)
        assert np.all(ref.rhs(cfg, 0.0, y) == 0.0)
        assert np.all(ref.rhs(cfg, 123.4, y) == 0.0)


@pytest.mark.parametrize("alloc", ["pinv", "nullspace"])
def test_allocation_solves_the_problem(alloc):
    """Both allocators give J u = nu - A exactly (J has rank 6); nullspace differs from pinv
    only inside null(J)."""
    for k, (R, wB, w, alpha, _) in enumerate(_states(10, 5)):
        y = np.concatenate([np.zeros(6), Rotation.from_matrix(R).as_quat(scalar_first=True),
                            wB, w, alpha])
        cfg = ref.LoopConfig(GEOM, ref.path("tiltrotor-wobble"), alloc)
        u, nu, A, J, _, _ = ref.control(cfg, 0.5 * k, y)
        assert _rel(J @ u, nu - A) < 1e-9
        up = ref.control(ref.LoopConfig(GEOM, cfg.path, "pinv"), 0.5 * k, y)[0]
        assert np.linalg.norm(J @ (u - up)) <= 1e-9 * np.linalg.norm(J @ up)


def test_J_at_hover_is_rank_6_and_ill_conditioned():
    y = ref.hover_state(GEOM)
    _, J = ref.affine(GEOM, np.eye(3), np.zeros(3), y[13:17], y[17:])
    _, sv, Vt = np.linalg.svd(J)
    cond = sv[0] / sv[-1]
    print(f"J at hover: sigma = {sv}, cond = {cond:.4g}")
    assert 3e-5 < sv[-1] < 5e-5 and 1.5e6 < cond < 3e6
    assert np.sum(sv > 1e-9 * sv[0]) == 6                   # rank 6 at a 1e-9 tolerance
    # null(J) is spanned by the alternating tilt and alternating thrust directions
    alt = np.array([1, -1, 1, -1]) / 2
    basis = np.array([np.concatenate([alt, 0 * alt]), np.concatenate([0 * alt, alt])])
    assert np.allclose(np.linalg.svd(basis @ Vt[6:].T, compute_uv=False), 1.0)


def test_closed_loop_jacobian_at_hover():
    """Holding hover, the linearised loop has the designed poles -2 (18, from (s + 2)^3 on six
    outputs) and two zero modes (pinv's neutral null-space coordinates); starting the circle
    from hover, u != 0 and the fastest mode is ~ -4e4 s^-1 (a null-space mode), ~ -1e2 at
    10 ms."""
    y = ref.hover_state(GEOM)
    ev = np.sort_complex(np.linalg.eigvals(
        ref.closed_loop_jacobian(ref.LoopConfig(GEOM, HOVER_REF), 0.0, y)))
    assert np.all(np.abs(ev[:18] + 2) < 0.05) and np.all(np.abs(ev[18:]) < 1e-2)
    circ = ref.LoopConfig(GEOM, ref.path("tiltrotor"))
    fast0 = np.min(np.linalg.eigvals(ref.closed_loop_jacobian(circ, 0.0, y)).real)
    y10 = ref.simulate(circ, 0.01, t_eval=[0.01])["y"][-1]
    fast10 = np.min(np.linalg.eigvals(ref.closed_loop_jacobian(circ, 0.01, y10)).real)
    print(f"fastest closed-loop eigenvalue: {fast0:.5g} s^-1 at t = 0, {fast10:.5g} at 10 ms")
    assert -6e4 < fast0 < -2e4 and -300 < fast10 < -50


def test_error_dynamics_analytic():
    """The analytic e(t) solves (D + 2)^3 e = 0 with the circle's initial errors, and
    |e(10)| = 4.44942e-7 m."""
    h = 1e-3
    ts = np.array([0.0, 0.7, 2.0])
    e = lambda t: _e_analytic(t)  # noqa: E731
    d1 = (e(ts + h) - e(ts - h)) / (2 * h)
    d2 = (e(ts + h) - 2 * e(ts) + e(ts - h)) / h**2
    d3 = (e(ts + 2 * h) - 2 * e(ts + h) + 2 * e(ts - h) - e(ts - 2 * h)) / (2 * h**3)
    assert np.allclose(d3 + 6 * d2 + 12 * d1 + 8 * e(ts), 0, atol=1e-4)  # FD: O(h^2) ~ 2e-5
    assert np.allclose(e(0.0), 0) and np.allclose(d1[0], [0, -1, 0], atol=1e-5)
    assert np.allclose(d2[0], [1, 0, 0], atol=1e-5)
    pd = ref.path("tiltrotor").position(0.0)
    assert np.allclose(-pd[1], [0, -1, 0]) and np.allclose(-pd[2], [1, 0, 0])  # from hover
    assert abs(np.linalg.norm(e(10.0)) / 4.44942e-7 - 1) < 1e-4


def test_circle_tracking_follows_the_error_dynamics():
    """The simulated error on the circle is the analytic one (exact linearisation), to 1e-4
    relative at 10 s where |e| = 4.4e-7 m, and the attitude stays level."""
    times = np.array([0.5, 1.0, 3.0, 6.0, 10.0])
    cfg = ref.LoopConfig(GEOM, ref.path("tiltrotor"))
    r = ref.simulate(cfg, 10.0, t_eval=times)
    pd = np.array([cfg.path.position(t)[0] for t in times])
    e, ea = r["p"] - pd, _e_analytic(times)
    print(f"|e(10)| simulated {np.linalg.norm(e[-1]):.6e}, analytic "
          f"{np.linalg.norm(ea[-1]):.6e}")
    assert np.all(np.linalg.norm(e - ea, axis=1) <= 1e-4 * np.linalg.norm(ea, axis=1))
    assert abs(np.linalg.norm(e[-1]) / 4.44942e-7 - 1) < 1e-4
    assert np.max(np.abs(r["rpy"])) < 1e-9 and np.max(np.abs(r["wB"])) < 1e-9


def test_attitude_error_follows_the_designed_dynamics():
    """Holding hover from a 1e-3 rad tilt about a non-principal axis n: the body turns about n
    only (e_R = -sin(theta) n), so theta^(3) + 6 theta'' + 12 theta' + 8 sin(theta) = 0 and
    theta = theta0 (1 + 2t + 2t^2) e^{-2t} up to theta^2/6 ~ 2e-7 relative. This checks the
    sign of e_R, the quaternion kinematics and the gyroscopic part of A (n is not principal,
    so w_B x I w_B != 0 and must be cancelled)."""
    th0, n = 1e-3, np.array([1.0, 2.0, 3.0]) / np.sqrt(14)
    y0 = ref.hover_state(GEOM)
    y0[6:10] = np.concatenate([[np.cos(th0 / 2)], np.sin(th0 / 2) * n])
    times = np.array([0.5, 1.0, 2.0, 3.0])
    r = ref.simulate(ref.LoopConfig(GEOM, HOVER_REF), 3.0, t_eval=times, y0=y0)
    theta = np.array([ref.attitude_angle(np.eye(3), R) for R in r["R"]])
    axis = np.array([Rotation.from_matrix(R).as_rotvec() for R in r["R"]]) / theta[:, None]
    expect = th0 * (1 + 2 * times + 2 * times**2) * np.exp(-2 * times)
    assert np.allclose(theta, expect, rtol=1e-5, atol=0) and np.allclose(axis, n, atol=1e-6)


@pytest.mark.slow
def test_integrators_agree_through_the_stiff_start():
    """DOP853 (the default) and Radau (implicit, for the -4e4 layer) agree over the first
    0.2 s of the wobble, actuator state included."""
    cfg = ref.LoopConfig(GEOM, ref.path("tiltrotor-wobble"))
    a = ref.simulate(cfg, 0.2, t_eval=[0.01, 0.2])
    b = ref.simulate(cfg, 0.2, t_eval=[0.01, 0.2], method="Radau")
    scale = np.concatenate([np.ones(13), np.full(4, W_HOVER), np.ones(4)])
    assert np.max(np.abs(a["y"] - b["y"]) / scale) < 1e-8


def test_run_reference_columns():
    times = np.array([0.0, 0.02, 0.04])
    out = ref.run_reference("tiltrotor-wobble", "nullspace", 0.04, times)
    cols = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw",
            *(f"omega{i}" for i in range(1, 5)), *(f"alpha{i}" for i in range(1, 5))]
    assert all(out[c].shape == (3,) for c in cols)
    assert np.allclose(out["omega1"][0], np.sqrt(W_HOVER)) and out["alpha2"][0] == 0
    assert np.allclose(out["omega3"] ** 2, out["w3"])
    assert np.max(np.abs(out["roll"][1:])) > 1e-9          # the wobble does turn the body
    assert np.all(out["att_err"] < 1e-9)                    # and tracks it exactly
    d = [out[k] - out[k + "_ref"] for k in "xyz"]
    assert np.allclose(out["err"], np.linalg.norm(d, axis=0), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="accepted"):
        ref.run_reference("tiltrotor-spiral", "pinv", 0.1, times)
