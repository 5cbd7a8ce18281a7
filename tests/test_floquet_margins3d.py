"""Issue 23 items 4 and 6 for the 3-D loop, the verdict at the scenario's own combination,
and the boundary scans shared with :mod:`tiltalloc.analysis.sampled`.

References are independent of the code under test: analytic thresholds for the scans;
python-control's ZOH (``control.sample_system``) of hand-built augmented plants and
:mod:`.sampled`'s dense delay chain for the sampled periodic loop's structured product; a
sampled, delayed loop simulated in Python on the 3-D loop's own nonlinear field (no
linearisation) for the delay boundary; solve_ivp runs of the nonlinear field from near the
orbit with the motor lag as lag states, with ``du_i -> g du_i`` and with ``u_i -> g u_i``
for the motor-lag boundary and the two gain forms.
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


#: a tracking error past this [m] has diverged (the start is 1 cm off the orbit)
DIVERGED = 1.0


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
            if worst > DIVERGED:  # gone: the adaptive steps of a diverging run only crawl
                return out + [worst]
        out.append(worst)
        x = system.wrap(x)
    return out


@pytest.mark.slow  # ~1 min per allocator: a Python-level sampled run of 20 periods
def test_3d_delay_boundary_holds_in_a_sampled_simulation_from_near_the_orbit(tiltrotor):
    """Predicted on the orbit at 10 Hz: stable with k samples of delay, unstable with
    k + 1 (pinv: k = 0, nullspace: k = 1).  The sampled, delayed nonlinear loop from 1 cm
    off the orbit's start: at k its error stays within the start's (it settles on the
    sampled loop's own orbit, a few mm off the continuous one), at k + 1 it passes 10 cm."""
    from tiltalloc.analysis import floquet_margins as FM

    res, lin = tiltrotor
    rate = 10.0
    k = FM.largest_stable_delay(lin, rate)
    assert k is not None and k >= 0
    x0 = res.orbit_start.copy()
    pert = x0.copy()
    pert[0] += 0.01
    inside = _sampled_run(res.system, (pert, x0), rate, k, 6)
    assert max(inside) < 0.02 and abs(inside[-1] - inside[-2]) < 1e-3
    outside = _sampled_run(res.system, (pert, x0), rate, k + 1, 6)
    assert outside[-1] > 0.1


@pytest.mark.slow
def test_3d_margins_and_verdict(tiltrotor):
    """orbit_margins for the 3-D loop: every boundary and both gain forms per actuator;
    the verdict at the scenario's own (continuous) combination: stable."""
    from tiltalloc.analysis.floquet_margins import orbit_margins

    res, lin = tiltrotor
    m = orbit_margins(res, simulate_checks=False, whole_input=False)
    # each kind checked against simulation from near the orbit by the tests above, but the
    # whole-input edge (its test xfails) and pinv's motor-lag boundary, the tracking's only
    # (its null space grows with any lag)
    assert m["confirmed"] is False and "gain_whole_input (" in m["note"]
    if res.allocator == "pinv":
        assert m["unconfirmed"] == ["motor_lag", "gain_whole_input"]
        assert "motor_lag (" in m["note"] and m["motor_lag_null_multiplier_at_floor"] > 1
    else:
        assert m["unconfirmed"] == ["gain_whole_input"]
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


def _period_errors(f, x, system, periods, sol_ref, extra=0):
    """solve_ivp (DOP853, rtol 1e-7) of ``f`` from ``x`` over whole periods: the largest
    position error against the reference orbit ``sol_ref`` in each, and the period-to-period
    change of the state at the period's end (system.norm on the plant's state); stops at
    inf once a run fails or passes 10 m."""
    T = system.period
    n = system.n
    scale = np.concatenate([system.scale, system.scale[system.M.S_W:][:extra]])
    errs, steps = [], []
    prev = x[:n].copy()
    for k in range(periods):
        sol = solve_ivp(f, (k * T, (k + 1) * T), x, method="DOP853", rtol=1e-7,
                        atol=1e-7 * scale, dense_output=True)
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            return errs + [math.inf], steps + [math.inf]
        ts = np.linspace(k * T, (k + 1) * T, 40)
        errs.append(max(float(np.linalg.norm(sol.sol(t)[:3] - sol_ref.sol(t - k * T)[:3]))
                        for t in ts))
        x = sol.y[:, -1].copy()
        x[:n] = system.wrap(x[:n])
        steps.append(system.norm(system.residual(x[:n], prev)))
        prev = x[:n].copy()
        if errs[-1] > 10.0:
            return errs + [math.inf], steps + [math.inf]
    return errs, steps


def _orbit(system, x0):
    return solve_ivp(system.field, (0.0, system.period), x0, method="DOP853", rtol=1e-10,
                     atol=1e-10 * system.scale, dense_output=True)


def _lagged_field(S, tau):
    """The nonlinear field with the motor lag 1/(tau s + 1) on each rotor's w' as lag states
    (z' = (u - z)/tau, the plant gets w' = z)."""
    iw, nr = S.M.S_W, S.nr

    def f(t, s):
        ds = S.field(t, s[:-nr])
        u = ds[iw:iw + nr].copy()
        ds[iw:iw + nr] = s[-nr:]
        return np.concatenate([ds, (u - s[-nr:]) / tau])
    return f


@pytest.mark.slow  # runs of 6 periods of the lagged nonlinear loop
def test_3d_motor_lag_boundary_holds_in_a_simulation_from_near_the_orbit(tiltrotor):
    """The lagged nonlinear loop (solve_ivp) from 1 cm off the orbit's start.

    nullspace: at 0.9 x the boundary predicted on the orbit it settles (the period-to-period
    change shrinks tenfold, onto the lagged loop's own orbit), at 1.1 x it does not.
    pinv: its null-space multiplier leaves the unit circle with any lag (on the orbit
    |mu| > 1.05 at 20 ms): the run at 20 ms tracks, but the alternating thrust's change per
    period grows period after period."""
    from tiltalloc.analysis import floquet_margins as FM

    res, lin = tiltrotor
    S = res.system
    iw, nr = S.M.S_W, S.nr
    x = res.orbit_start.copy()
    x[0] += 0.01
    s0 = np.concatenate([x, S.field(0.0, x)[iw:iw + nr]])
    ref = _orbit(S, res.orbit_start)
    if res.allocator == "pinv":
        assert np.max(np.abs(lin.lag_null(0.02))) > 1.05
        T = S.period
        c = [S.null_coordinates(s0[:-nr])[1]]
        s = s0
        for k in range(4):
            sol = solve_ivp(_lagged_field(S, 0.02), (k * T, (k + 1) * T), s, method="DOP853",
                            rtol=1e-7, atol=1e-7 * np.concatenate([S.scale, S.scale[iw:][:nr]]))
            s = sol.y[:, -1]
            c.append(S.null_coordinates(s[:-nr])[1])
        assert float(np.linalg.norm(s[:3] - ref.sol(0.0)[:3])) < 1e-3
        d = np.abs(np.diff(c))[1:]
        assert np.all(d[1:] > 1.1 * d[:-1]), c
        return
    tau = FM.motor_lag_boundary(lin)
    assert 0.05 < tau < 0.5
    _, inside = _period_errors(_lagged_field(S, 0.9 * tau), s0, S, 6, ref, nr)
    assert inside[-1] < 0.1 * inside[1]
    _, outside = _period_errors(_lagged_field(S, 1.1 * tau), s0, S, 6, ref, nr)
    assert outside[-1] > 0.5 * outside[1]


def _fd_multipliers(S, f, x0, rel=1e-6):
    """The period map's multipliers of the field ``f`` at ``x0`` by central differences of
    whole runs (solve_ivp DOP853, rtol 1e-10) from x0 perturbed along each tangent direction
    (S.retract / S.residual: the attitude by 3 numbers): simulations from near the orbit,
    not the linearisation under test."""
    T = S.period

    def run(x):
        return solve_ivp(f, (0.0, T), x, method="DOP853", rtol=1e-10,
                         atol=1e-10 * S.scale).y[:, -1]

    xT = run(x0)
    cols = []
    for j in range(len(S.tscale)):
        d = np.zeros(len(S.tscale))
        d[j] = rel * S.tscale[j]
        rp = S.residual(run(S.retract(x0, d)), xT)
        rm = S.residual(run(S.retract(x0, -d)), xT)
        cols.append((rp - rm) / (2 * d[j]))
    return np.linalg.eigvals(np.array(cols).T)


@pytest.mark.slow  # four finite-difference monodromies (40 one-period runs each)
def test_3d_gain_on_the_deviation_holds_in_simulation_from_near_the_orbit(tiltrotor):
    """du_1 -> g du_1 (u = u*(t) + g (u - u*(t)), u* the orbit's) in the nonlinear field:
    the period map's multipliers by differences of runs from the orbit's start perturbed
    (the orbit does not move: du = 0 on it); 3 % inside each finite edge of dw1's interval
    every counted |mu| < 1, 3 % outside one is > 1 (pinv: its two neutral null-space ones,
    the nearest to 1, set aside as the margin does)."""
    from tiltalloc.analysis import floquet_margins as FM

    res, lin = tiltrotor
    S = res.system
    iw = S.M.S_W
    ref = _orbit(S, res.orbit_start)
    T = S.period

    def scaled(i, g):
        def f(t, x):
            ds = S.field(t, x)
            us = S.field(t % T, ref.sol(t % T))[iw + i]
            ds[iw + i] = us + g * (ds[iw + i] - us)
            return ds
        return f

    def radius(mu):
        if res.allocator == "pinv":
            mu = np.delete(mu, np.argsort(np.abs(mu - 1.0))[:2])
        return float(np.max(np.abs(mu)))

    lo, up = FM.gain_interval(lin, 0)
    checked = 0
    for edge, inward in ((lo, 1.03), (up, 1 / 1.03)):
        if not 0 < edge < math.inf:
            continue
        checked += 1
        r_in = radius(_fd_multipliers(S, scaled(0, edge * inward), res.orbit_start))
        r_out = radius(_fd_multipliers(S, scaled(0, edge / inward), res.orbit_start))
        assert r_in < 1.0 < r_out, (edge, r_in, r_out)
    assert checked >= 1


@pytest.mark.slow  # ~6 moved 3-D orbits and four runs
@pytest.mark.xfail(reason="issue 23: the whole-input edge is not confirmed on the 3-D loop: "
                   "from near the last stable g's orbit the run at the g where the scan lost "
                   "it does not grow (tiltrotor + nullspace upper, + pinv lower)", strict=False)
def test_3d_whole_input_gain_edge_holds_in_simulation(tiltrotor):
    """tilt-rotor, alpha1' -> g alpha1': the edge from the moved orbits.  The loop with the
    input scaled (solve_ivp on the field, the rate multiplied by g here) from 1 cm off the
    last stable g's moved orbit: its error against that orbit shrinks period after period
    there, and grows at the g where the scan lost the orbit."""
    from tiltalloc.analysis.floquet_margins import whole_input_gains

    res, lin = tiltrotor
    S = res.system
    iw = S.M.S_W
    w = whole_input_gains(res, 4)
    assert w["input"] == "dalpha1"

    def scaled(g):
        def f(t, x):
            ds = S.field(t, x)
            ds[iw + 4] *= g
            return ds
        return f

    edges = 0
    for side in ("lower", "upper"):
        if w[side] is None:
            continue
        edges += 1
        x = np.array(w[side + "_orbit_start"])
        ref = solve_ivp(scaled(w[side]), (0.0, S.period), x, method="DOP853", rtol=1e-10,
                        atol=1e-10 * S.scale, dense_output=True)
        x[0] += 0.01
        # the tracking error against the moved orbit (pinv's null space may drift on it)
        inside, _ = _period_errors(scaled(w[side]), x, S, 6, ref)
        assert inside[-1] < inside[-2] < inside[-3], (side, inside)
        outside, _ = _period_errors(scaled(w[side + "_unstable_at"]), x, S, 6, ref)
        assert outside[-1] > outside[-2] > outside[-3], (side, outside)
    assert edges >= 1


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
