"""The null-space drift predicted from the slow flow against simulation (issue 24, items 1-2).

References independent of the code under test: the simulated slope is a least-squares fit
to the project's simulation (never the slow flow), checked itself against SciPy's adaptive
DOP853 on the loop's field; the angle sweep's zeros are where docs/theory/null-drift.md puts
them (0 and 90 degrees) and its symmetry (theta <-> 90 - theta) is the theory's, not a run's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.alloc.errors import ConfigError, UnknownAllocatorError

ND = pytest.importorskip("tiltalloc.analysis.null_drift")
NS = pytest.importorskip("tiltalloc.analysis.null_drift_sweep")
T = 2.0 * math.pi


def _rel(p: float, s: float) -> float:
    return abs(p - s) / abs(s)


def test_rotation_key_turns_the_path_about_its_start():
    from tiltalloc.alloc.scenario import resolve_scenario
    from tiltalloc.alloc.tilt3d.paths import evaluate_path, pack_path

    base = pack_path(resolve_scenario("tiltrotor").data["reference"])
    turned = pack_path(resolve_scenario("tiltrotor", None,
                                        {"reference.rotation": 40.0}).data["reference"])
    th = math.radians(40.0)
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0],
                  [0, 0, 1.0]])
    p0 = evaluate_path(base, 0.0)[0]
    for t in (0.0, 0.7, 2.9, 5.1):
        a, b = evaluate_path(base, t), evaluate_path(turned, t)
        np.testing.assert_allclose(b[0], p0 + R @ (a[0] - p0), atol=1e-12)
        np.testing.assert_allclose(b[1:], a[1:] @ R.T, atol=1e-12)


def test_major_axis_angle_of_the_builtin_ellipse():
    from tiltalloc.alloc.scenario import resolve_scenario

    sc = resolve_scenario("tiltrotor-ellipse")
    assert NS.major_axis_angle(sc) == pytest.approx(30.0, abs=1e-9)
    sc2 = resolve_scenario("tiltrotor-ellipse", None, {"reference.rotation": 45.0})
    assert NS.major_axis_angle(sc2) == pytest.approx(75.0, abs=1e-9)


@pytest.mark.slow
def test_simulated_slope_against_an_independent_adaptive_solver():
    """The project's 3-D run (compiled, adaptive) against SciPy DOP853 on System3D.field:
    the loop is stiff at hover, so the slope is trusted only if both agree."""
    from tiltalloc.analysis.floquet_systems import system_for

    sim = ND.simulated_rate("tiltrotor-ellipse", "pinv")
    s = system_for("tiltrotor-ellipse", "pinv")
    ks = np.arange(0, 31)
    sol = solve_ivp(s.field, (0.0, 30 * s.period), s.start(), method="DOP853", rtol=1e-10,
                    atol=1e-10 * s.scale, t_eval=ks * s.period)
    assert sol.status == 0
    C = np.array([s.null_coordinates(x) for x in sol.y.T])
    sel = ks >= 4
    for j, nm in enumerate(s.null_names):
        ref = np.polyfit(ks[sel] * s.period, C[sel, j], 1)[0]
        assert _rel(sim[nm], ref) < 1e-4, (nm, sim[nm], ref)


@pytest.mark.slow
@pytest.mark.parametrize("start", [None, [0.2, -0.1, 0.05]])
def test_3d_ellipse_prediction_holds_to_2_percent(start):
    ov = None if start is None else {"initial.position": start}
    nd = ND.null_drift("tiltrotor-ellipse", "pinv", overrides=ov)
    assert nd.coordinates == ["alternating_tilt", "alternating_thrust"]
    # the thrust's rate barely moves over the window: F at the start's orbit is the slope
    assert _rel(nd.predicted_rate["alternating_thrust"],
                nd.simulated_rate["alternating_thrust"]) < 0.02
    # the tilt's rate moves with the drifting thrust: the integrated flow's slope
    for nm in nd.coordinates:
        assert _rel(nd.predicted_slope[nm], nd.simulated_rate[nm]) < 0.02, nm
    assert all(nd.drifts().values())


@pytest.mark.slow
@pytest.mark.parametrize("start", [None, [-0.15, 0.1, 0.0]])
def test_wobble_prediction(start):
    ov = None if start is None else {"initial.position": start}
    nd = ND.null_drift("tiltrotor-wobble", "pinv", overrides=ov)
    assert _rel(nd.predicted_rate["alternating_thrust"],
                nd.simulated_rate["alternating_thrust"]) < 0.02
    for nm in nd.coordinates:
        assert _rel(nd.predicted_slope[nm], nd.simulated_rate[nm]) < 0.02, nm


@pytest.mark.slow
@pytest.mark.parametrize("start", [None, [1.0, -0.5]])
def test_planar_ellipse_prediction(start):
    ov = None if start is None else {"initial.position": start}
    nd = ND.null_drift("ellipse", "pinv", overrides=ov)
    assert nd.coordinates == ["split"]
    assert _rel(nd.predicted_rate["split"], nd.simulated_rate["split"]) < 0.05
    assert _rel(nd.predicted_slope["split"], nd.simulated_rate["split"]) < 0.01


@pytest.mark.slow
def test_level_tiltrotor_predicts_no_drift():
    nd = ND.null_drift("tiltrotor", "pinv")
    for nm in nd.coordinates:
        bound = ND.NO_DRIFT * nd.scale[nm] / nd.period
        assert abs(nd.predicted_rate[nm]) < bound, nm
        assert abs(nd.simulated_rate[nm]) < bound, nm      # the reference agrees
    assert not any(nd.drifts().values())
    assert nd.scale["alternating_thrust"] > 1e4           # the hover w, not 1


@pytest.mark.slow
def test_angle_sweep_zeros_and_symmetry_where_the_theory_puts_them():
    angles = np.array([0.0, 20.0, 45.0, 70.0, 90.0])
    sw = NS.ellipse_angle_sweep(angles_deg=angles)
    np.testing.assert_array_equal(sw.angles_deg, angles)
    th = sw.predicted["alternating_thrust"]
    big = np.max(np.abs(th))
    assert big > 1.0
    scale = {"alternating_tilt": 1.0, "alternating_thrust": 1.3e5}
    for nm in sw.predicted:
        for i in (0, 4):  # 0 and 90 degrees: the mirror through an arm
            assert abs(sw.predicted[nm][i]) * T < ND.NO_DRIFT * scale[nm], (nm, i)
            assert abs(sw.simulated[nm][i]) * T < ND.NO_DRIFT * scale[nm], (nm, i)
    # the diagonal mirror: theta and 90 - theta drift alike in the thrust
    assert abs(th[1] - th[3]) < 0.01 * big
    # predicted against simulated, the thrust's rate barely moving over the window
    sim = sw.simulated["alternating_thrust"]
    assert np.max(np.abs(th - sim)) < 0.01 * big
    d = sw.to_dict()
    assert set(d) >= {"angles_deg", "predicted", "simulated"}
    import matplotlib

    matplotlib.use("Agg")
    fig = sw.plot()
    assert "deg" in fig.axes[-1].get_xlabel()


def test_bad_input_is_a_typed_one_line_error():
    with pytest.raises(UnknownAllocatorError) as exc:
        ND.null_drift("tiltrotor-ellipse", "nosuch")
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="accepted alternating_tilt") as exc:
        ND.null_drift("tiltrotor-ellipse", "pinv", coordinates=["split"])
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="planar"):
        NS.ellipse_angle_sweep("fl3")
    with pytest.raises(ConfigError, match="no major axis"):
        NS.ellipse_angle_sweep("tiltrotor", angles_deg=[0.0])
    with pytest.raises(ConfigError, match="angles_deg"):
        NS.ellipse_angle_sweep(angles_deg=[float("nan")])


def test_bad_rotation_exits_2_with_one_line(run_cli):
    rc, out, err = run_cli("analyze", "tiltrotor-ellipse", "--set", "reference.rotation=400")
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "reference.rotation" in lines[0]
    rc, out, err = run_cli("analyze", "tiltrotor-ellipse", "--allocator", "nosuch")
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "nosuch" in lines[0]


@pytest.mark.slow  # the whole analyze of the 3-D loop (its Floquet analysis)
def test_analyze_writes_the_drift_keys(run_cli, tmp_path):
    """drift.coordinates, drift.predicted_rate, drift.simulated_rate (fixed names), beside
    the Floquet section's drift.per_period, and the printed lines."""
    import json

    out = tmp_path / "a.json"
    rc, text, err = run_cli("analyze", "tiltrotor", "--no-gain-scan", "--map-points", "5",
                            "--json", out)
    assert rc == 0, err
    doc = json.loads(out.read_text())
    dr = doc["drift"]
    assert dr["coordinates"] == ["alternating_tilt", "alternating_thrust"]
    assert set(dr["predicted_rate"]) == set(dr["simulated_rate"]) == set(dr["coordinates"])
    assert "per_period" in doc["floquet"]["drift"]
    assert doc["floquet"]["drift"]["predicted_rate"] == dr["predicted_rate"]
    assert "alternating_thrust no drift" in text and "null-space drift (" in text


@pytest.mark.slow
def test_the_slow_flow_predicts_2000_s_of_once_per_period_samples():
    """The rate is not constant (the tilt's grows threefold over the run): the slow flow
    integrated from the orbit the start reaches follows the simulation's samples."""
    r = ND.long_run_check("tiltrotor-ellipse", "pinv", t_end=2000.0)
    assert r["t"][-1] > 1990.0 and len(r["t"]) > 300
    for nm, worst in r["worst"].items():
        assert worst < 1e-3, (nm, worst)
    assert r["total_drift"]["alternating_thrust"] > 1e3


def _spin_reversed(tmp_path):
    """tiltrotor-ellipse with every rotor's spin reversed (the tiltrotor file, spins
    flipped, the ellipse's [reference] as --set keys)."""
    from pathlib import Path

    import tiltalloc.alloc.scenarios as S
    from tiltalloc.alloc.scenario import load_scenario, resolve_scenario

    base = (Path(S.__file__).parent / "tiltrotor.toml").read_text()
    flipped = (base.replace("spin = -1", "spin = X").replace("spin = 1", "spin = -1")
               .replace("spin = X", "spin = 1").replace('name = "tiltrotor"',
                                                        'name = "tiltrotor-spun"'))
    assert flipped.count("spin = 1") == 2 and flipped.count("spin = -1") == 2
    path = tmp_path / "spun.toml"
    path.write_text(flipped)
    ref = resolve_scenario("tiltrotor-ellipse").data["reference"]
    sets = [f"reference.{k}={','.join(map(repr, ref[k]))}"
            for k in ("centre", "cos_x", "sin_x", "cos_y", "sin_y")]
    return load_scenario(str(path), sets)


@pytest.mark.slow
def test_spin_reversal_flips_the_tilt_alone(tmp_path):
    """The premise of the theory's zero at 0 degrees (docs/theory/null-drift.md): reversing
    every spin maps (tilt, thrust) and their flow by diag(-1, +1)."""
    p, info = ND.predicted_rate("tiltrotor-ellipse", "pinv")
    q, jnfo = ND.predicted_rate(_spin_reversed(tmp_path), "pinv")
    assert jnfo["at"]["alternating_tilt"] == pytest.approx(-info["at"]["alternating_tilt"],
                                                           rel=1e-8)
    assert jnfo["at"]["alternating_thrust"] == pytest.approx(
        info["at"]["alternating_thrust"], rel=1e-8)
    assert q["alternating_tilt"] == pytest.approx(-p["alternating_tilt"], rel=1e-6)
    assert q["alternating_thrust"] == pytest.approx(p["alternating_thrust"], rel=1e-6)
