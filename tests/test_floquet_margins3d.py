"""Issue 23 items 4 and 6 for the 3-D loop, the verdict at the scenario's own combination,
and the boundary scans shared with :mod:`tiltalloc.analysis.sampled`.

References are independent of the code under test: analytic thresholds for the scans;
python-control's ZOH (``control.sample_system``) of hand-built augmented plants and
:mod:`.sampled`'s dense delay chain for the sampled periodic loop's structured product; a
sampled, delayed loop simulated in Python on the 3-D loop's own nonlinear field (no
linearisation) for the delay boundary; solve_ivp runs of the loop with ``u_i -> g u_i`` for
the whole-input gain edge.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.analysis.boundary import first_loss, lowest_stable

T = 2.0 * math.pi


def test_first_loss_and_lowest_stable_find_analytic_thresholds():
    grid = np.geomspace(1e-3, 10.0, 30)
    assert abs(first_loss(lambda x: x < 2.5, grid, 1e-8) / 2.5 - 1) < 1e-7
    assert first_loss(lambda x: True, grid, 1e-8) == math.inf
    assert first_loss(lambda x: False, grid, 1e-8) == 0.0
    # a stable window below an unstable band is not taken for the boundary
    assert abs(lowest_stable(lambda f: f > 3.7 or f < 0.01, grid, 1e-8) / 3.7 - 1) < 1e-7
    assert lowest_stable(lambda f: f < 5.0, grid, 1e-8) == math.inf
    assert lowest_stable(lambda f: True, grid, 1e-8) == grid[0]


def _lti_lin(A, B, K, lagged):
    """An autonomous (LTI) OrbitLinearisation from matrices, no null space."""
    from tiltalloc.analysis.floquet_orbitlin import OrbitLinearisation

    lin = OrbitLinearisation.__new__(OrbitLinearisation)
    lin.res = SimpleNamespace(null=np.zeros(0))
    lin.T, lin.steps, lin.autonomous = 1.0, 4, True
    lin.times = lin._nodes()
    N = len(lin.times)
    lin._set(np.repeat(A[None], N, 0), np.repeat(B[None], N, 0), np.repeat(K[None], N, 0),
             lagged, [f"u{i}" for i in range(B.shape[1])])
    return lin


@pytest.fixture(scope="module")
def lti():
    rng = np.random.default_rng(3)
    n, m = 4, 2
    A = rng.normal(size=(n, n)) * 0.5
    B = rng.normal(size=(n, m))
    # a stabilising law (continuous LQR-like by pole placement)
    K = -np.asarray(control.place(A, B, [-1.0, -1.5, -2.0, -2.5]))
    return A, B, K


def test_structured_delay_product_matches_the_dense_chain(lti):
    """largest_stable_delay on the orbit's structured product = analysis.sampled's dense
    z^-k chain on python-control's ZOH."""
    from tiltalloc.analysis import floquet_margins as FM
    from tiltalloc.analysis import sampled as S

    A, B, K = lti
    lin = _lti_lin(A, B, K, [0])
    rl = SimpleNamespace(A_p=A, B_p=B, K=K, input_names=["u0", "u1"])
    for rate in (5.0, 20.0, 100.0):
        assert FM.largest_stable_delay(lin, rate, k_max=400) == S.largest_stable_delay(rl, rate)
    assert abs(FM.lowest_stable_rate(lin, rel=1e-8) / S.lowest_stable_rate(rl, rel=1e-8)
               - 1) < 1e-6


def test_sampled_loop_with_motor_lag_matches_a_hand_built_zoh(lti):
    """The lag's states in the ZOH: the radius of the sampled, delayed, lagged loop against
    control.sample_system of the augmented plant built here."""
    A, B, K = lti
    n, m = B.shape
    tau, rate, d = 0.08, 20.0, 1
    lin = _lti_lin(A, B, K, [0])
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n], Aa[:n, n], Aa[n, n] = A, B[:, 0], -1.0 / tau
    Ba = np.zeros((n + 1, m))
    Ba[:n, 1], Ba[n, 0] = B[:, 1], 1.0 / tau
    dz = control.sample_system(control.ss(Aa, Ba, np.eye(n + 1), 0), 1.0 / rate, "zoh")
    Ka = np.hstack([K, np.zeros((m, 1))])
    N = n + 1 + d * m
    S = np.zeros((N, N))
    S[:n + 1, :n + 1] = dz.A
    S[:n + 1, n + 1:] = dz.B
    S[n + 1:, :n + 1] = Ka
    want = float(np.max(np.abs(np.linalg.eigvals(S))))
    Phi, Gam, Ks, per = lin._sample_maps(rate, tau)
    P = np.eye(N)
    P[:n + 1] = Phi[0] @ P[:n + 1] + Gam[0] @ P[N - m:]
    P[n + 1:] = Ks[0] @ np.eye(N)[:n + 1]
    assert abs(lin.radius(P, per) - want) < 1e-9
    assert lin.sampled_stable(rate, d, tau) == (want < 1.0)


# --- the 3-D loop (slow: its compile, cold minutes) ----------------------------------------

@pytest.fixture(scope="module", params=["pinv", "nullspace"])
def tiltrotor(request):
    from tiltalloc.analysis.floquet import floquet_analysis
    from tiltalloc.analysis.floquet_orbitlin import linearise

    res = floquet_analysis("tiltrotor", request.param)
    return res, linearise(res)


@pytest.mark.slow
@pytest.mark.xfail(reason="issue 23: the 3-D margins do not pass this check yet (CI on "
                   "34b6178); analyze prints them as unconfirmed", strict=False)
def test_3d_linearisation_reproduces_the_orbit_multipliers(tiltrotor):
    """The split loop closed again (A_p + B_p K) has the orbit's multipliers: the null-space
    ones to 1e-4 and the 18 tracking ones near 0."""
    res, lin = tiltrotor
    M = lin.reduce(lin.monodromy(lin.closed()))
    assert M.shape == (20, 20)  # the tangent space
    mu = np.linalg.eigvals(M)
    big = np.sort(np.abs(mu))[-2:]
    assert np.allclose(big, np.sort(np.abs(res.null)), atol=1e-4)
    # the tracking ones (exp(-2 T) = 3.5e-6, a defective cluster: each spread by the cube
    # root of the linearisation's error) well inside
    assert np.all(np.sort(np.abs(mu))[:18] < 1e-2)
    assert lin.input_names[:4] == ["dw1", "dw2", "dw3", "dw4"] and lin.lagged == [0, 1, 2, 3]


def _sampled_run(system, x0, rate, delay, periods):
    """The 3-D loop's own nonlinear field, its rates a' = u taken at each sample instant,
    held and applied ``delay`` samples late (solve_ivp per sample); the largest tracking
    error |p - p_orbit(t)| in each period, against the continuous orbit from x0."""
    from tiltalloc.alloc.tilt3d import model as M

    iw = M.S_W
    h = system.period / round(rate * system.period)
    n_s = round(system.period / h)
    ref = solve_ivp(system.field, (0.0, system.period), x0[1], method="DOP853", rtol=1e-10,
                    atol=1e-10 * system.scale, dense_output=True)
    x = x0[0].copy()
    queue = [system.field(0.0, x)[iw:]] * delay
    out = []
    for _ in range(periods):
        worst = 0.0
        for j in range(n_s):
            t = j * h
            queue.append(system.field(t, x)[iw:])
            u = queue.pop(0)

            def f(tt, s, u=u):
                ds = system.field(tt, s)
                ds[iw:] = u
                return ds

            sol = solve_ivp(f, (t, t + h), x, method="RK45", rtol=1e-8,
                            atol=1e-8 * system.scale)
            x = sol.y[:, -1]
            if not np.all(np.isfinite(x)):
                return out + [math.inf]
            worst = max(worst, float(np.linalg.norm(x[:3] - ref.sol(t + h)[:3])))
        out.append(worst)
        x = system.wrap(x)
    return out


@pytest.mark.slow  # ~1 min per allocator: a Python-level sampled run of 20 periods
@pytest.mark.xfail(reason="issue 23: the 3-D margins do not pass this check yet (CI on "
                   "34b6178); analyze prints them as unconfirmed", strict=False)
def test_3d_delay_boundary_holds_in_a_sampled_simulation_from_near_the_orbit(tiltrotor):
    """Predicted on the orbit at 10 Hz: stable with k samples of delay, unstable with
    k + 1.  The sampled, delayed nonlinear loop from 1 cm off the orbit's start: its error
    shrinks at k and grows at k + 1."""
    from tiltalloc.analysis import floquet_margins as FM

    res, lin = tiltrotor
    rate = 10.0
    k = FM.largest_stable_delay(lin, rate)
    assert k is not None and k >= 1
    x0 = res.orbit_start.copy()
    pert = x0.copy()
    pert[0] += 0.01
    inside = _sampled_run(res.system, (pert, x0), rate, k, 10)
    assert inside[-1] < 0.3 * inside[0]
    outside = _sampled_run(res.system, (pert, x0), rate, k + 1, 10)
    assert outside[-1] > outside[2]


@pytest.mark.slow
def test_3d_margins_and_verdict(tiltrotor):
    """orbit_margins for the 3-D loop: every boundary and both gain forms per actuator;
    the verdict at the scenario's own (continuous) combination: stable."""
    from tiltalloc.analysis.floquet_margins import orbit_margins

    res, lin = tiltrotor
    m = orbit_margins(res, simulate_checks=False, whole_input=False)
    assert m["confirmed"] is False and "unconfirmed" in m["note"]  # until the xfails pass
    assert m["largest_stable_delay_samples"] >= 1
    assert 0 < m["lowest_stable_rate_Hz"] < 100 and 0 < m["motor_lag_boundary_s"] < 10
    names = [g["input"] for g in m["gain_margins_deviation"]]
    assert names == [f"dw{i}" for i in range(1, 5)] + [f"dalpha{i}" for i in range(1, 5)]
    for g in m["gain_margins_deviation"]:
        assert g["lower"] < 1.0 < g["upper"]
    v = m["verdict"]
    assert v["combination"] == "continuous controller, no delay, ideal motors"
    assert v["stable"] is True
    assert "on the orbit at continuous controller" in v["line"]


@pytest.mark.slow  # ~10 moved 3-D orbits and two runs
@pytest.mark.xfail(reason="issue 23: the 3-D margins do not pass this check yet (CI on "
                   "34b6178); analyze prints them as unconfirmed", strict=False)
def test_3d_whole_input_gain_edge_holds_in_simulation(tiltrotor):
    """tilt-rotor, alpha1' -> g alpha1': the edge from the moved orbits; from the scenario's
    start the run settles just inside it (g = the last stable) and not at the loss."""
    from tiltalloc.analysis.floquet_margins import whole_input_from_start, whole_input_gains

    res, lin = tiltrotor
    w = whole_input_gains(res, 4)
    assert w["input"] == "dalpha1"
    for side in ("lower", "upper"):
        if w[side] is None:
            continue
        assert whole_input_from_start(res.system, 4, w[side])["settles"]
        assert not whole_input_from_start(res.system, 4, w[side + "_unstable_at"])["settles"]


@pytest.mark.slow  # the whole analyze (its drift analysis minutes under load)
def test_analyze_with_a_motor_lag_names_the_combination(run_cli, tmp_path):
    """Issue 25's newcomer run (motor lag 50 ms on fl3 + nullspace, here also sampled at
    50 Hz with 1 sample delay) exits 0 with the verdict at that combination."""
    import json

    out = tmp_path / "a.json"
    rc, text, err = run_cli("analyze", "fl3", "--allocator", "nullspace", "--set",
                            "motor.time_constant=0.05", "--set", "controller.rate=50",
                            "--set", "controller.delay=1", "--set", "sim.dt=0.001",
                            "--no-gain-scan", "--json", out)
    assert rc == 0, err
    assert "on the orbit at 50 Hz, 1 sample delay, 50 ms motors:" in text
    v = json.loads(out.read_text())["floquet"]["scenario_verdict"]
    assert v["combination"] == "50 Hz, 1 sample delay, 50 ms motors"
    assert isinstance(v["stable"], bool)


@pytest.mark.slow  # the orbit of fl3 + nullspace (~40 s)
def test_verdict_at_the_combination_against_todays_boundaries():
    """The verdict at the scenario's own combination on the circle against today's
    rotating-frame boundaries (analysis.sampled on the RealLoop): stable at k samples of
    delay at 100 Hz, not at k + 1; with a continuous controller, stable at 0.9 tau0 and not
    at 1.1 tau0."""
    from tiltalloc.alloc.scenario import load_scenario
    from tiltalloc.analysis import sampled as S
    from tiltalloc.analysis.floquet import floquet_analysis
    from tiltalloc.analysis.floquet_margins import stability_verdict
    from tiltalloc.analysis.floquet_orbitlin import linearise
    from tiltalloc.analysis.realloop import real_loop

    res = floquet_analysis("fl3", "nullspace")
    lin = linearise(res)
    rl = real_loop("fl3", "nullspace", delta=res.drift["at_orbit_start"][0])
    k = S.largest_stable_delay(rl, 100.0)
    tau0 = S.motor_lag_boundary(rl, [0, 1])
    base = ["allocator.name=nullspace", "sim.dt=0.001"]
    for d, want in ((k, True), (k + 1, False)):
        res.system.original = load_scenario("fl3", base + ["controller.rate=100",
                                                           f"controller.delay={d}"])
        v = stability_verdict(res, lin)
        assert v["stable"] is want
        assert v["combination"] == f"100 Hz, {d} samples delay, ideal motors"
        assert v["delay_margin_samples"] == k - d
    for f, want in ((0.9, True), (1.1, False)):
        res.system.original = load_scenario("fl3", base + [f"motor.time_constant={f * tau0!r}"])
        v = stability_verdict(res, lin)
        assert v["stable"] is want
        assert v["combination"].startswith("continuous controller, no delay, ")
        assert abs(v["motor_lag_boundary_s"] / tau0 - 1) < 1e-2
