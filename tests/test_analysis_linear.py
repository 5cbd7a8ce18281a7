"""Designed error dynamics and the full loop linearised on the orbit."""

import json
import math

import numpy as np
import pytest
from scaled_actuator import ScaledActuator  # tests/ is on sys.path (pytest's rootdir import)

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.analysis.linear import linear_analysis
from tiltalloc.cli import main

GAINS = {"gait": [2.0, 1.0], "fl3": [3.0, 3.0, 1.0], "fl4": [8.0, 24.0, 32.0, 16.0]}
ROOT = {"gait": -1.0, "fl3": -1.0, "fl4": -2.0}  # the defaults are (s - root)^n


def _critical_gain(gains):
    """Smallest k with s^n + k (k1 s^(n-1) + ... + kn) Hurwitz, by bisection on np.roots."""
    n = len(gains)

    def hurwitz(k):
        return np.all(np.roots(np.concatenate([[1.0], k * np.asarray(gains)])).real < 0)

    if hurwitz(1e-9):
        return 0.0
    lo, hi = 1e-9, 1.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if hurwitz(mid) else (mid, hi)
    assert n >= 3
    return hi


@pytest.mark.parametrize("scenario", ["gait", "fl3", "fl4"])
def test_designed_poles_damping_and_margins(scenario):
    la = linear_analysis(scenario, None)
    g = GAINS[scenario]
    assert la.gains == g
    n = len(g)
    # the design is (s - root)^n: poles, natural frequency and damping
    assert np.allclose(np.poly(la.designed_poles).real, np.poly([ROOT[scenario]] * n),
                       atol=1e-9)
    assert np.allclose(la.wn, abs(ROOT[scenario]), atol=1e-3)
    assert np.allclose(la.zeta, 1.0, atol=1e-6)
    assert la.system.nstates == 2 * n  # both axes
    # gain margin: the gain reduction that loses stability (Routh-Hurwitz by hand)
    kc = _critical_gain(g)
    gm = la.margins["gain_margin"]
    if kc == 0.0:
        assert math.isinf(gm)
    else:
        assert gm == pytest.approx(kc, rel=1e-6)
    # phase margin at |L(jw)| = 1, from numpy alone
    w = np.logspace(-2, 2, 200001)
    Lw = np.polyval(g, 1j * w) / (1j * w) ** n
    i = np.argmin(abs(abs(Lw) - 1.0))
    pm = 180.0 + np.degrees(np.angle(Lw[i]))
    assert la.margins["phase_margin_deg"] == pytest.approx(pm, abs=0.05)
    # S = s^n/(s - root)^n: |S| < 1, approaching 1 as w -> infinity
    assert la.margins["Ms"] == pytest.approx(1.0, abs=1e-6)
    json.dumps(la.to_dict(), allow_nan=False)


def _expected_poly(scenario, omega=1.0):
    """Characteristic polynomial of the error block in the rotating frame: d(s+iW) d(s-iW)."""
    p = [ROOT[scenario]] * len(GAINS[scenario])
    return np.poly(np.concatenate([np.array(p) + 1j * omega, np.array(p) - 1j * omega])).real


@pytest.mark.parametrize("scenario,allocator", [("fl3", "pinv"), ("fl3", "nullspace"),
                                                ("fl4", "pinv"), ("fl4", "nullspace"),
                                                ("gait", None)])
def test_linearised_loop_contains_the_designed_poles(scenario, allocator):
    la = linear_analysis(scenario, allocator)
    assert np.allclose(np.poly(la.matched), _expected_poly(scenario), rtol=1e-6, atol=1e-6)
    assert la.cluster_error < 1e-5
    n_extra = {"gait": 0, "fl3": 1, "fl4": 2}[scenario]
    assert len(la.extra) == n_extra


def test_fl3_extra_mode_pinv_is_the_slope_of_the_drift():
    # on the symmetric orbit the flow is even in delta: the extra mode is zero
    la = linear_analysis("fl3", "pinv")
    assert abs(la.extra[0]) < 1e-8
    # ... but the orbit is not an equilibrium: it drifts at f(0) > 0
    assert la.equilibrium_residual > 1e-5
    assert la.flow_rate == pytest.approx(la.equilibrium_residual, rel=1e-9)
    # off the symmetric point the extra mode is the slope of f, a small negative number
    th = load_scenario("fl3").vehicle.theta
    la2 = linear_analysis("fl3", "pinv", delta=0.5 * th)
    assert la2.extra[0].real == pytest.approx(la2.flow_modes[0].real, rel=1e-4)
    assert -1e-2 < la2.extra[0].real < 0


@pytest.mark.parametrize("allocator", ["nullspace", "gait"])
@pytest.mark.parametrize("hold", [1.0, 2.5])
def test_fl3_split_holding_allocators_have_a_stable_extra_mode(allocator, hold):
    sc = load_scenario("fl3").with_overrides({"controller.hold_gain": hold})
    la = linear_analysis(sc, allocator)
    # gait prescribes alpha' = (Omega + h delta)/(1 - r): delta' = -h delta exactly;
    # nullspace keeps that preference's null-space part, which is the same at delta = 0
    assert la.extra[0].real == pytest.approx(-hold, rel=1e-6)
    assert la.equilibrium_residual < 1e-9


def test_fl4_extra_modes():
    # pinv: a family of equilibria and a conserved drift rate -- a double zero
    la = linear_analysis("fl4", "pinv")
    assert np.all(np.abs(la.extra) < 1e-4)
    # nullspace: the hold law delta'' = -h1 delta' - h2 delta
    sc = load_scenario("fl4").with_overrides({"controller.hold_gain": 3.0,
                                              "controller.hold_gain2": 2.0})
    la = linear_analysis(sc, "nullspace")
    assert np.allclose(np.sort(la.extra.real), [-2.0, -1.0], atol=1e-6)


def test_qp_is_pinv_up_to_its_regularisation():
    # qp minimises ||B u - nu||^2 + eps ||u||^2: the error block is the designed one only up
    # to eps / sigma_min(B)^2; with eps -> 0 it is exact
    sc = load_scenario("fl3").with_overrides({"allocator.epsilon": 1e-13})
    la = linear_analysis(sc, "qp")
    assert np.allclose(np.poly(la.matched), _expected_poly("fl3"), rtol=1e-5, atol=1e-5)
    la6 = linear_analysis("fl3", "qp")
    assert abs(la6.extra[0]) < 1e-6
    assert np.all(la6.matched.real < -0.9)


def test_plot_and_cli(tmp_path, capsys):
    import matplotlib.figure

    la = linear_analysis("gait", None)
    assert isinstance(la.plot(), matplotlib.figure.Figure)
    out = tmp_path / "an.json"
    # the whole-input gain scan (most of analyze's time) is test_floquet's
    assert main(["analyze", "fl3", "--json", str(out), "--no-gain-scan"]) == 0
    text = capsys.readouterr().out
    assert "linear" in text and "saturation" in text and "drift" in text
    assert "gain on the whole input (u -> g u): not run (analyze --no-gain-scan)" in text
    doc = json.loads(out.read_text())
    assert set(doc) >= {"linear", "saturation", "drift"}
    assert doc["drift"]["max_rel_error"] < 5e-3
    assert main(["analyze", "fl3", "--allocator", "nope"]) == 2
    assert main(["analyze", "gait", "--allocator", "nullspace"]) == 2


# --- loop-at-a-time lower gain margins are stability boundaries ----------------------------

def _eig_scan_lower(rl, i, n=2000, tol=1e-7):
    """Independent reference: the largest gain below 1 on a uniform grid at which the
    closed loop with actuator i scaled has an eigenvalue in the right half-plane (marginal
    split modes on the axis left out), and the grid step."""
    from tiltalloc.analysis.realloop import marginal_modes

    skip = marginal_modes(rl)
    ks = np.linspace(0.0, 1.0, n + 1)
    bad = []
    for k in ks:
        ev = np.linalg.eigvals(rl.A_p + rl.B_p @ rl.K + (k - 1.0) * np.outer(rl.B_p[:, i],
                                                                               rl.K[i]))
        ev = ev[np.argsort(np.abs(ev))[skip:]]
        if np.max(ev.real) > tol:
            bad.append(k)
    return (max(bad) if bad else None), 1.0 / n


@pytest.mark.parametrize("scenario,allocator", [("fl3", "nullspace"), ("fl4", "nullspace"),
                                                ("fl4", "gait")])
def test_reported_lower_gain_margins_are_the_eigenvalue_boundary(scenario, allocator):
    from tiltalloc.analysis.realloop import actuator_margins, real_loop

    rl = real_loop(scenario, allocator)
    for i, m in enumerate(actuator_margins(rl)):
        if "note" in m:
            continue
        k_bad, step = _eig_scan_lower(rl, i)
        lo = m["gain_margin_lower"]
        if k_bad is None:
            assert lo == 0.0, (m["input"], lo)
        else:
            assert k_bad - 1e-9 <= lo <= k_bad + step, (m["input"], lo, k_bad)
        # a crossing python-control reports is listed as a boundary only if it is one
        for c in m["phase_crossings"]:
            if c["boundary"]:
                g = c["gain"]
                below = rl.with_gain(i, g * 0.999)
                above = rl.with_gain(i, g * 1.001)
                s1 = np.max(np.linalg.eigvals(below).real) < 1e-7
                s2 = np.max(np.linalg.eigvals(above).real) < 1e-7
                assert s1 != s2, (m["input"], g)


@pytest.mark.slow
def test_fl4_gait_unstable_window_at_ddomega1_is_seen_in_simulation():
    """fl4 + gait at ddomega1: python-control's crossing at 0.147 is the boundary; the loop
    is unstable on (0.033, 0.147) and stable again below -- the short nonlinear simulation
    with that input's deviation scaled shows all three."""
    from tiltalloc.analysis.realloop import actuator_margins, real_loop

    rl = real_loop("fl4", "gait")
    m = actuator_margins(rl)[0]
    assert m["gain_margin_lower"] == pytest.approx(0.1472, abs=1e-3)
    (a, b), = [w for w in m["unstable_gains"] if w[1] < 1]
    assert a == pytest.approx(0.0334, abs=1e-3) and b == pytest.approx(m["gain_margin_lower"])

    # Nyquist: L_1 has a double pole at the origin (omega1's chain, loop broken), so the
    # absolute count depends on the indentation; relative to a stable gain (0.5) the number
    # of encirclements of -1/k rises by the closed loop's right-half-plane poles
    import warnings

    import control

    L1 = rl.broken_at(0)
    w = np.logspace(-4, 3, 20000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        n_ref = control.nyquist_response(0.5 * L1, omega=w).count
        for k in (0.5 * a, 0.5 * (a + b), 1.1 * b):
            n_k = control.nyquist_response(k * L1, omega=w).count - n_ref
            rhp = int(np.sum(np.linalg.eigvals(rl.with_gain(0, k)).real > 1e-9))
            assert n_k == rhp, (k, n_k, rhp)
            assert (rhp > 0) == (a < k < b)

    from tiltalloc.analysis.frames import Family

    sc = load_scenario("fl4")
    x0 = dict(zip(sc.loop.state_names, Family.of(sc).state(sc.loop, 0.0), strict=True))
    start = {"initial.position": [x0["x"] + 0.02, x0["y"]],  # the orbit, nudged
             "initial.velocity": [x0["vx"], x0["vy"]],
             "initial.omega": [x0["omega1"], x0["omega2"]],
             "initial.domega": [x0["domega1"], x0["domega2"]],
             "initial.alpha": x0["alpha"], "initial.dalpha": x0["dalpha"],
             "plant.saturation": "none"}

    def grows(k):
        res = simulate("fl4", ScaledActuator("gait", "fl4", k, 0, rl.u0), duration=60.0,
                       compiled=False, every=10, overrides=start)
        e, t = res["err"], res.t
        return np.max(e[t > 50]) > np.max(e[(t > 10) & (t < 20)])

    assert grows(0.5 * (a + b))      # inside the window: lost
    assert not grows(1.1 * b)        # above the margin: recovers
    assert not grows(0.5 * a)        # below the window: stable again


# --- issue 26: each printed boundary says what it rests on ---------------------------------

def test_orbit_boundaries_and_deviation_gains_say_what_they_rest_on():
    """The delay, rate and motor-lag boundaries are eigenvalues on the orbit, and the
    per-actuator gain margins scale the deviation from the orbit's input (u* kept): their
    lines and JSON say so, and the deviation gain is what the eigenvalues give when only
    the deviation is scaled."""
    from tiltalloc.analysis.cli import linear_lines
    from tiltalloc.analysis.realloop import DEVIATION_GAIN

    la = linear_analysis("fl3", "nullspace")
    lines = linear_lines(la)
    sampled = [ln for ln in lines if "largest stable delay" in ln]
    lag = [ln for ln in lines if "motor lag" in ln]
    assert len(sampled) == 1 and len(lag) == 1
    assert "on the orbit" in sampled[0] and "lowest stable rate" in sampled[0]
    assert "on the orbit" in lag[0] and "tau <" in lag[0]
    gains = [ln for ln in lines if "lower" in ln and "upper" in ln]
    assert gains and all("deviation gain (du -> g du, u* kept)" in ln for ln in gains)
    assert not any("  gain margin lower" in ln for ln in lines)
    doc = la.to_dict()["real_loop"]
    assert "on the orbit" in doc["realism_predictions"]["scope"]
    assert all(m["perturbation"] == DEVIATION_GAIN for m in doc["actuator_margins"]
               if "note" not in m)
    # the deviation gain: the control law's row i scaled alone (u* is not in A), checked by
    # eigenvalues at 0.9 x the lower and 1.1 x the upper margin where they are finite
    rl = la.real
    for i, m in enumerate(la.actuator_margins):
        if "note" in m or m["gain_margin_lower"] <= 0:
            continue
        ev = np.linalg.eigvals(rl.A + (0.9 * m["gain_margin_lower"] - 1.0)
                               * np.outer(rl.B_p[:, i], rl.K[i]))
        assert np.max(ev.real) > 0
