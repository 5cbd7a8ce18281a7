"""Issue 11: true certificates, python-control models of the real loop, periodic drift."""

import math

import control
import numpy as np
import pytest
from scaled_actuator import ScaledActuator  # tests/ is on sys.path (pytest's rootdir import)
from scipy.integrate import solve_ivp
from shared_results import FL4_GAIT_SATURATION, fl4_gait_saturation

from tiltalloc.alloc import simulate
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.analysis.drift import drift_analysis
from tiltalloc.analysis.frames import Family, from_world, rotating_field
from tiltalloc.analysis.linear import linear_analysis, rotating_jacobian
from tiltalloc.analysis.realloop import real_loop
from tiltalloc.analysis.saturation import saturation_analysis
from tiltalloc.analysis.verify import (
    certificate_heading,
    converges,
    initial_overrides,
    log_volume,
    realisable_fraction,
    verify_region,
)


def test_gait_certificate_holds_on_500_samples_and_a_tripled_one_is_refuted():
    sa = saturation_analysis("gait", None, n_samples=10, seed=0, n_directions=2)
    c = sa.certificate
    assert c["status"] == "certified"
    assert c["n_samples"] >= 500 and c["n_boundary"] >= 50
    assert c["n_converged"] == c["n_samples"]
    assert sa.to_dict()["status"] == "certified"
    assert certificate_heading(c) == f"CERTIFIED ({c['n_samples']} samples)"  # no split: q > 0
    sc = resolve_scenario("gait")
    v = verify_region(sc, Family.of(sc), 9.0 * np.asarray(c["W"]), 500,
                      np.random.default_rng(3), 40.0, stop_at_first=True)
    assert v["refuted"]  # the ellipsoid scaled x3: a start inside diverges


def test_fl4_pinv_is_not_certified_and_says_why():
    sa = saturation_analysis("fl4", "pinv", n_samples=10, seed=0, n_directions=1)
    d = sa.to_dict()
    assert d["status"] == "none"
    assert "not an equilibrium" in d["reason"] or "not asymptotically stable" in d["reason"]


_PREF = {"allocator.use_preference": True}


@pytest.mark.parametrize("scenario,allocator,ov", [
    ("fl3", "nullspace", None), ("fl3", "gait", None), ("fl3", "qp", _PREF),
    ("fl4", "nullspace", None),
    # the analysis the split-held test of test_analysis_saturation.py reads too (its 60
    # samples, 2 directions): computed once, on one worker
    pytest.param("fl4", "gait", None, marks=pytest.mark.xdist_group(FL4_GAIT_SATURATION)),
    ("fl4", "qp", _PREF)])
@pytest.mark.slow  # 500 sampled starts per region: 5-55 s of CPU each
def test_each_verified_region_holds_on_500_samples_after_its_shrink(scenario, allocator, ov):
    sc = resolve_scenario(scenario, allocator, ov)
    if (scenario, allocator) == ("fl4", "gait"):
        sa = fl4_gait_saturation()
    else:
        sa = saturation_analysis(sc, None, n_samples=10, seed=0, n_directions=1)
    c = sa.certificate
    assert c["status"] == "verified", c["reason"]
    assert c["n_samples"] >= 500 and c["n_converged"] == c["n_samples"]
    assert c["n_boundary"] >= 50
    assert 0 < c["shrink"] <= 1 and f"x{c['shrink']:.3g}" in c["reason"]
    cov = c["coverage"]
    assert cov["split_coordinates"] == sc.loop.split_order
    assert cov["max_abs_psi"] > 0.5 * cov["psi_semi_axis"]  # psi != 0 is sampled
    assert cov["fraction_beyond_tenth"] > 0.5
    # the region really is the kept ellipsoid shrunk by the reported factor
    cmp_ = c["comparison"]
    kept = cmp_[c["construction"]]
    assert np.linalg.slogdet(c["W"])[1] == pytest.approx(kept["log_det"], abs=1e-9)
    assert kept["log_det"] == pytest.approx(
        kept["lmi_log_det"] + 2 * len(c["W"]) * math.log(c["shrink"]), abs=1e-6)
    # what is verified is the ellipsoid's part with q > 0: its share is said and counted
    real = c["realisable"]
    assert 0 < real["fraction"] <= 1 and real == kept["realisable"]
    assert real["log_volume"] == pytest.approx(
        log_volume(c["W"]) + math.log(real["fraction"]), abs=1e-9)
    if real["fraction"] < 1:
        assert f"realisable fraction {real['fraction']:.3g}" in c["reason"]
        assert f"{100 * real['fraction']:.0f} % of it" in certificate_heading(c)
    # both constructions verified: the one kept is the larger on its part with q > 0
    other = cmp_["lyapunov" if c["construction"] == "sector" else "sector"]
    if other["certified"]:
        assert kept["log_volume_realisable"] >= other["log_volume_realisable"]
        assert "both constructions verified, the larger kept" in c["reason"]
    else:
        assert c["construction"] == "sector" or "sector LMI gave no region" in c["reason"] \
            or "no shrink" in c["reason"]
    first = c["first_divergence"]
    if c["shrink"] < 1:  # a start of a larger region tried before diverged in the full loop
        assert first["scale"] > c["shrink"]
        x = np.asarray(first["point"])
        W_then = np.asarray(c["W"]) * (first["scale"] / c["shrink"]) ** 2
        assert x @ np.linalg.solve(W_then, x) <= 1 + 1e-9
        fam = Family.of(sc)
        ov = initial_overrides(sc, fam, x)
        assert ov is not None
        # The start that shrank the region lies at the edge of the basin: what ends the orbit
        # is a propeller driven to its lower limit (at omega = 0, B loses rank), and a start on
        # that edge grazes it.  Which side it falls on is decided by the last bits of the
        # arithmetic, which differ between machines (numba compiles for the host CPU, FMA
        # contraction included): FL4 + gait's start here stops a propeller at -0.23 rad/s, the
        # same start scaled by 0.99 converges with 11 rad/s left.  So the start must diverge,
        # or graze the limit: come within 1 % of the orbit's propeller speed (~76 rad/s) of it,
        # 3x the -0.23 rad/s overshoot seen here and 15x below the 11 rad/s of a start that
        # converges with room to spare.
        res = simulate(sc, duration=c["duration"], every=50, overrides=ov)
        lowest = min(np.nanmin(res["omega1"]), np.nanmin(res["omega2"]))
        edge = max(float(sc.get("limits.omega_min")), 0.0) + 0.01 * float(np.sqrt(fam.q(0.0))[0])
        assert not converges(sc, ov, c["duration"], 1e-3, 0.0) or lowest <= edge, lowest
    else:
        assert first is None
    d = sa.to_dict()
    assert d["status"] == "verified" and d["reason"] == c["reason"]


def test_a_certificate_on_fewer_samples_than_its_definition_is_preliminary():
    """The quick report's 150 samples: ``preliminary (150 samples)`` in the summary, the JSON
    and the report's findings, never CERTIFIED or VERIFIED."""
    from tiltalloc.analysis.cli import saturation_lines
    from tiltalloc.analysis.saturation import N_CERTIFICATE
    from tiltalloc.reports.findings import findings

    assert N_CERTIFICATE == 500
    sa = saturation_analysis("gait", None, n_samples=10, seed=0, n_directions=2,
                             n_certificate=150)
    c = sa.certificate
    assert c["status"] == "preliminary" and c["kind"] == "certified"
    assert c["n_samples"] == 150 and c["n_converged"] == 150 and c["n_required"] == 500
    text = "\n".join(saturation_lines(sa))
    assert "  certificate        preliminary (150 samples): " in text
    assert "CERTIFIED" not in text and "VERIFIED" not in text
    d = sa.to_dict()
    assert d["status"] == "preliminary" and d["certificate"]["kind"] == "certified"
    said = " ".join(findings({}, analyses={"page": d}))
    assert "certificate preliminary (150 samples)" in said
    assert "CERTIFIED" not in said and "VERIFIED" not in said


def test_realisable_fraction_matches_a_recount_through_the_world_state():
    """The share of the ellipsoid whose starts need no negative thrust, recounted on other
    draws by a route of its own: a start is realisable iff the world state built from it
    (speeds sqrt(max(q, 0))) gives back its coordinates."""
    from tiltalloc.analysis.frames import to_world
    from tiltalloc.analysis.roa import roa_ellipsoid, sample_in_ellipsoid
    from tiltalloc.analysis.satmodel import linearised_model

    sc = resolve_scenario("fl3", "nullspace")
    fam, loop = Family.of(sc), sc.loop
    W = np.asarray(roa_ellipsoid(linearised_model(sc, real_loop(sc)))["W"])
    r = realisable_fraction(sc, fam, W)
    assert 0 < r["fraction"] < 1 and r["n_draws"] == 4000
    X = sample_in_ellipsoid(W, 4000, np.random.default_rng(11))
    back = np.array([from_world(loop, fam, to_world(loop, fam, x, 0.0), 0.0) for x in X])
    ok = np.all(np.abs(back - X) <= 1e-6 * (1.0 + np.abs(X)), axis=1)
    assert abs(ok.mean() - r["fraction"]) < 4.0 * math.sqrt(2.0) * r["std_error"]
    # the volume of that part: the ellipsoid's (unit ball's, closed form for d = 7) times it
    d = len(W)
    ball = 16.0 * math.pi ** 3 / 105.0
    assert d == 7
    assert r["log_volume"] == pytest.approx(
        math.log(ball) + 0.5 * np.linalg.slogdet(W)[1] + math.log(r["fraction"]), rel=1e-12)
    assert log_volume(np.diag([4.0, 9.0])) == pytest.approx(math.log(6.0 * math.pi))


def test_sector_lmi_satisfies_its_own_lmis_and_vdot_is_negative_with_the_dead_zone():
    from tiltalloc.analysis.roa import roa_ellipsoid
    from tiltalloc.analysis.satmodel import linearised_model

    sc = resolve_scenario("fl3", "nullspace")
    rl = real_loop(sc)
    lm = linearised_model(sc, rl)
    assert np.allclose(lm.A_cl, rl.A)  # the model is the full linearised loop
    e = roa_ellipsoid(lm)
    W, G, S = np.asarray(e["W"]), np.asarray(e["G"]), np.diag(e["S"])
    A, B, K = lm.A_cl, lm.B, lm.K
    n, m = B.shape
    assert np.all(e["S"] > 0)
    # the LMIs, rebuilt here in physical coordinates and congruence-normalised by
    # diag(W)^(-1/2) (which keeps their signs), checked by their eigenvalues
    Dn = np.diag(1.0 / np.sqrt(np.diag(W)))
    M1 = np.block([[A @ W + W @ A.T, B @ S - W @ G.T], [S @ B.T - G @ W, -2 * S]])
    Tn = np.block([[Dn, np.zeros((n, m))], [np.zeros((m, n)), np.eye(m)]])
    assert np.max(np.linalg.eigvalsh(Tn @ M1 @ Tn)) < 0
    for i in range(m):
        r = (K[i] - G[i]) @ W
        M2 = np.block([[Dn @ W @ Dn, (Dn @ r)[:, None]], [(Dn @ r)[None, :], np.ones((1, 1))]])
        assert np.min(np.linalg.eigvalsh(M2)) > -1e-7
    # the dead-zone is reached inside the ellipsoid (else the sector condition says nothing)
    assert np.max(np.sqrt(np.einsum("ij,jk,ik->i", K, W, K))) > 1.0
    # V = x' W^-1 x decreases on the linearised loop with the dead-zone applied: the real
    # one-sided omega >= omega_min and the symmetric model; interior and boundary points
    P = np.linalg.inv(W)
    rng = np.random.default_rng(5)
    Lc = np.linalg.cholesky(W)
    z = rng.standard_normal((4000, n))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    X = z * np.concatenate([np.ones(1000), rng.random(3000) ** (1.0 / n)])[:, None] @ Lc.T
    V = X @ K.T
    n_sat = 0
    for dz in (np.minimum(V + 1.0, 0.0), V - np.clip(V, -1.0, 1.0)):
        dX = X @ A.T - dz @ B.T
        vdot = 2.0 * np.einsum("ij,jk,ik->i", X, P, dX)
        assert np.all(vdot < 0)
        n_sat += int(np.sum(np.any(dz != 0, axis=1)))
    assert n_sat > 100


@pytest.mark.parametrize("scenario,allocator", [("fl3", "nullspace"), ("gait", None),
                                                ("fl4", "gait")])
def test_real_loop_model_poles_are_the_jacobian_eigenvalues(scenario, allocator):
    la = linear_analysis(scenario, allocator)
    cl = la.closed_loop
    assert isinstance(cl, control.StateSpace)
    assert "f_x" in cl.input_labels and "e_px" in cl.output_labels
    A, _ = rotating_jacobian(scenario, allocator, rel_step=1e-6)
    # the Jacobian computed with its own step: its eigenvalues, matched one to one
    p = np.sort_complex(control.poles(cl))
    e = np.sort_complex(np.linalg.eigvals(cl.A))
    assert np.max(np.abs(p - e)) < 1e-9
    # and the loop assembled from its parts (plant, control law) is the loop
    rl = la.real
    assert np.allclose(rl.A_p + rl.B_p @ rl.K, rl.A, rtol=1e-6, atol=1e-6)
    assert np.allclose(A, rl.A, rtol=1e-5, atol=1e-5)


def test_real_loop_step_response_matches_a_small_nonlinear_simulation():
    sc = resolve_scenario("fl3", "nullspace")
    rl = real_loop(sc)
    cl, fam = ClosedLoop(sc), Family.of(sc)
    f0 = 1e-3  # N, rotating frame x
    t = np.linspace(0, 5, 101)
    lin = control.forced_response(rl.closed_loop, t, np.vstack(
        [np.full_like(t, f0), np.zeros((1 + rl.B_u.shape[1], len(t)))])).outputs[:2]
    y0 = from_world(sc.loop, fam, fam.state(sc.loop, 0.0), 0.0)
    sol = solve_ivp(lambda tt, y: rotating_field(cl, fam, y, 0.0, force=np.array([f0, 0.0])),
                    (0, 5), y0, t_eval=t, rtol=1e-10, atol=1e-13)
    nl = sol.y[:2]
    scale = np.max(np.abs(lin))
    assert scale > 0
    assert np.max(np.abs(nl - lin)) < 0.01 * scale


def _grows(k, i, u0):
    res = simulate("gait", ScaledActuator("pinv", "gait", k, i, u0), duration=60.0,
                   compiled=False, every=10,
                   overrides={"initial.position": [0.05, 0.0], "initial.velocity": [0.0, -10.0],
                              "plant.saturation": "none"})
    e, t = res["err"], res.t
    return np.max(e[t > 50]) > np.max(e[(t > 10) & (t < 20)])


def test_actuator_gain_margin_agrees_with_a_gain_search_in_simulation():
    la = linear_analysis("gait", None)
    m = la.actuator_margins[1]
    k_lo = m["gain_margin_lower"]
    assert 0.05 < k_lo < 0.95  # a finite gain-reduction margin at omega2^2
    assert m["gain_interval_eig"][0] == pytest.approx(k_lo, rel=1e-3)
    u0 = la.real.u0
    assert _grows(0.95 * k_lo, 1, u0)       # below the margin the simulated loop is lost
    assert not _grows(1.05 * k_lo, 1, u0)   # above it, it recovers


def test_ellipse_drift_predicted_within_half_a_percent():
    """Against the converged reference (ode3 at a tenth of the scenario's step), whose own
    convergence is checked: a further halving of the step moves q by far less than the
    prediction's error, and over the first periods it is SciPy's DOP853 at tight tolerance."""
    d = drift_analysis("ellipse", "pinv", t_start=100.0, t_end=2000.0)
    ref = d.reference
    sc = resolve_scenario("ellipse", "pinv")
    assert ref["dt"] == pytest.approx(sc.get("sim.dt") / 10) and ref["run_dt"] == sc.get("sim.dt")
    for t in (500.0, 1000.0, 2000.0):
        i = d.times.index(t)
        for q in ("q1", "q2"):
            assert d.rel_error[q][i] < 5e-3, (t, q, d.rel_error[q][i])
    assert d.drifts and d.reference_kind == "fourier"
    # the scenario's own fixed-step run is 0.1-0.3 % off the reference: said beside
    i = d.times.index(2000.0)
    assert 1e-4 < max(d.run_error["q1"][i], d.run_error["q2"][i]) < 1e-2


@pytest.mark.slow  # the 2000 s ellipse at a twentieth of its step, and SciPy over 20 s
def test_the_drift_reference_is_converged():
    """The drift's reference (ode3 at a tenth of the scenario's step): a further halving of
    the step moves q at 2000 s by < 1e-5, far below the prediction's error, and over the
    first 20 s it is SciPy's DOP853 at rtol 1e-10."""
    d = drift_analysis("ellipse", "pinv", t_start=100.0, t_end=2000.0)
    ref = d.reference
    sc = resolve_scenario("ellipse", "pinv")
    half = simulate(sc, duration=2000.0, dt=ref["dt"] / 2, every=2000)
    i = d.times.index(2000.0)
    for k, q in (("q1", half.q1[-1]), ("q2", half.q2[-1])):
        assert abs(q - d.simulated[k][i]) / q < 1e-5, (k, q, d.simulated[k][i])
    # and over 20 s the reference's ode3 at that step is SciPy's DOP853 at rtol 1e-10
    cl = ClosedLoop(sc)
    sol = solve_ivp(cl.field, (0.0, 20.0), sc.initial_state(), method="DOP853", rtol=1e-10,
                    atol=1e-10)
    short = simulate(sc, duration=20.0, dt=ref["dt"], every=20)
    ix = sc.loop.index
    for name in ("omega1", "omega2"):
        a, b = float(sol.y[ix[name], -1]), float(short[name][-1])
        assert abs(a - b) <= 1e-6 * abs(a), (name, a, b)


def test_circle_only_analyses_refuse_a_fourier_path():
    with pytest.raises(ConfigError, match="does not apply to reference.kind=fourier"):
        linear_analysis("ellipse")
    with pytest.raises(ConfigError, match="does not apply to reference.kind=fourier"):
        saturation_analysis("ellipse")


@pytest.mark.parametrize("args", [["fl3", "--set", "controller.gains=-3,3,1"],
                                  ["gait", "--allocator", "nullspace"]])
def test_analyze_bad_input_is_one_line_and_exit_2(run_cli, args):
    rc, _, err = run_cli("analyze", *args)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_ellipse_orbit_is_not_a_relative_equilibrium_but_the_circle_is():
    from tiltalloc.analysis.frames import is_relative_equilibrium

    assert is_relative_equilibrium(resolve_scenario("fl3").reference)
    assert not is_relative_equilibrium(resolve_scenario("ellipse").reference)
    assert math.isfinite(Family.of(resolve_scenario("ellipse")).period)


def _discrete_grows(Phi, Gam, K, k, n_steps=4000):
    """The sampled loop y[n+1] = Phi y[n] + Gam K y[n-k], iterated directly."""
    rng = np.random.default_rng(0)
    hist = [rng.standard_normal(len(Phi)) * 1e-3 for _ in range(k + 1)]
    y = hist[-1]
    first = None
    for i in range(n_steps):
        y = Phi @ y + Gam @ (K @ hist[-1 - k])
        hist.append(y)
        hist = hist[-(k + 1):]
        if i == n_steps // 4:
            first = np.linalg.norm(y)
    return np.linalg.norm(y) > first


def test_sampled_delay_boundary_against_a_direct_recursion():
    from scipy.signal import cont2discrete

    from tiltalloc.analysis.sampled import largest_stable_delay

    rl = real_loop("fl3", "nullspace")
    k = largest_stable_delay(rl, 100.0)
    assert 5 < k < 100
    Phi, Gam, *_ = cont2discrete((rl.A_p, rl.B_p, np.eye(len(rl.A_p)), 0 * rl.B_p), 0.01,
                                 method="zoh")
    assert not _discrete_grows(Phi, Gam, rl.K, k)
    assert _discrete_grows(Phi, Gam, rl.K, k + 1)


def test_motor_lag_boundary_against_the_exact_gait_model():
    # the gait loop is exactly x' = A x + B w with w = K x (unsaturated): a lag on w from
    # the analytic model must lose stability at the tau the linearised real loop predicts
    from tiltalloc.analysis.sampled import motor_lag_boundary
    from tiltalloc.analysis.satmodel import saturated_model

    rl = real_loop("gait")
    tau = motor_lag_boundary(rl, [0, 1])
    m, _ = saturated_model("gait")
    n, k = m.A.shape[0], m.B.shape[1]

    def top(t):
        M = np.block([[m.A, m.B], [m.K / t, -np.eye(k) / t]])
        return np.max(np.linalg.eigvals(M).real)

    assert math.isfinite(tau) and top(0.99 * tau) < 0 < top(1.01 * tau)
    assert n == 4


# --- predictions against the simulator's sampled, delayed and motor-lag modes --------------

_NEAR = {"fl3": {"initial.omega": [75.98356856515926] * 2, "initial.alpha": 0.0},
         "gait": {"initial.omega": [75.98356856515926] * 2}}


def _sim_unstable(scenario, allocator, ov, T=200.0):
    """Started 5 cm off the orbit: does the error grow (or the run stop) in the full loop?"""
    o = {"initial.position": [0.05, 0.0], "initial.velocity": [0.0, -10.0],
         **_NEAR[scenario], **ov}
    res = simulate(scenario, allocator, duration=T, every=10, overrides=o)
    if not res.ok:
        return True
    e, t = res["err"], res.t
    late, mid = np.max(e[t > 0.8 * T]), np.max(e[(t > 0.3 * T) & (t < 0.45 * T)])
    return bool(late > 0.5 or late > 1.5 * mid)


def test_largest_stable_delay_at_100_hz_matches_the_sampled_simulator():
    from tiltalloc.analysis.sampled import largest_stable_delay

    k = largest_stable_delay(real_loop("fl3", "nullspace"), 100.0)
    assert not _sim_unstable("fl3", "nullspace", {"controller.rate": 100.0,
                                                  "controller.delay": k})
    assert _sim_unstable("fl3", "nullspace", {"controller.rate": 100.0,
                                              "controller.delay": k + 1})


def test_lowest_stable_rate_matches_the_sampled_simulator_to_5_percent():
    from tiltalloc.analysis.sampled import lowest_stable_rate

    f = lowest_stable_rate(real_loop("fl3", "nullspace"))
    for g, unstable in ((0.95 * f, True), (1.05 * f, False)):
        dt = 1.0 / g / round(1.0 / g / 0.001)  # the period a whole number of steps
        assert _sim_unstable("fl3", "nullspace", {"controller.rate": g, "sim.dt": dt}) \
            == unstable


@pytest.mark.parametrize("scenario,allocator", [("fl3", "nullspace"), ("gait", "pinv")])
def test_motor_lag_boundary_matches_the_simulator_to_5_percent(scenario, allocator):
    from tiltalloc.analysis.sampled import motor_lag_boundary

    tau = motor_lag_boundary(real_loop(scenario, allocator), [0, 1])
    assert math.isfinite(tau)
    assert not _sim_unstable(scenario, allocator, {"motor.time_constant": 0.95 * tau})
    assert _sim_unstable(scenario, allocator, {"motor.time_constant": 1.05 * tau})
