"""The 3-D gait, compare/sweep on the 3-D loop, and the report's 3-D section (issue 22,
items 2, 4 and 5).

References are independent of the code under test: the null-space coordinates and the
schedule are written here from the issue's definition, and the gait loop is integrated by
scipy's solve_ivp on tests/reference3d.py's plant (numpy, no tiltalloc code).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import reference3d as REF  # tests/ is on sys.path (pytest rootdir import)

import tiltalloc

TWO_PI = 2.0 * math.pi
TIGHT = {"sim.rtol": 1e-12, "sim.atol": 1e-12}
#: the design's coordinates: alternating tilt, alternating thrust of (w1..w4, a1..a4)
C_DESIGN = np.zeros((2, 8))
C_DESIGN[0, 4:] = np.array([1, -1, 1, -1]) / 4
C_DESIGN[1, :4] = np.array([1, -1, 1, -1]) / 4
W_HOVER = 0.429 * 9.8 / (4 * 8.048e-6)   # design section 10: m g / 4 K_F


def _coords(res) -> np.ndarray:
    """(rows, 2) alternating tilt and thrust of a run's recorded actuator state."""
    om = res.omegas()
    x = np.concatenate([om * np.abs(om), res.tilts()], axis=1)
    return x @ C_DESIGN.T


@pytest.mark.parametrize("name", ["tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble"])
def test_gait_holds_both_coordinates_at_their_start_values(name):
    """Held (no schedule): over 30 s the alternating tilt stays at its start value to 1e-9
    rad and the alternating thrust to 1e-9 of the hover w, while the loop tracks; pinv's
    coordinates move by far more over the same run (issue 22, item 2)."""
    res = tiltalloc.simulate(name, "gait", duration=30.0)
    assert res.ok, res.message
    c = _coords(res)
    dev = np.abs(c - c[0])
    assert dev[:, 0].max() < 1e-9
    assert dev[:, 1].max() < 1e-9 * W_HOVER
    assert res["err"][-1] < 1e-6 and res["att_err"].max() < 1e-6
    p = _coords(tiltalloc.simulate(name, "pinv", duration=30.0))
    assert np.abs(p - p[0])[:, 1].max() > 1e3 * dev[:, 1].max()


def _gait_reference(name: str, sched: dict[str, tuple[float, float]], gain: float,
                    t_end: float, times) -> dict:
    """The gait loop by solve_ivp (DOP853, rtol 1e-12) on reference3d's plant: the inputs
    solve [J; C] u = [nu - A; c_d' + K (c_d - C x)] with numpy, c_d(t) = c(0) +
    a (cos t - 1) + b sin t for each coordinate (period 2 pi)."""
    geom = REF.tiltrotor()
    cfg = REF.LoopConfig(geom, REF.path(name), "pinv")
    y0 = REF.hover_state(geom)
    c0 = C_DESIGN @ y0[13:21]
    ab = np.array([sched.get("alternating_tilt", (0.0, 0.0)),
                   sched.get("alternating_thrust", (0.0, 0.0))])

    def rhs(t, y):
        _, nu, A, J, vdot, wBdot = REF.control(cfg, t, y)
        cd = c0 + ab[:, 0] * (math.cos(t) - 1.0) + ab[:, 1] * math.sin(t)
        dcd = -ab[:, 0] * math.sin(t) + ab[:, 1] * math.cos(t)
        d = dcd + gain * (cd - C_DESIGN @ y[13:21])
        u = np.linalg.solve(np.vstack([J, C_DESIGN]), np.concatenate([nu - A, d]))
        q, wB = y[6:10], y[10:13]
        qdot = 0.5 * np.concatenate([[-q[1:] @ wB], q[0] * wB + np.cross(q[1:], wB)])
        return np.concatenate([y[3:6], vdot, qdot, wBdot, u])

    from scipy.integrate import solve_ivp

    scale = np.ones(21)
    scale[13:17] = W_HOVER
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", t_eval=times, rtol=1e-12,
                    atol=1e-13 * scale)
    assert sol.success, sol.message
    return {"t": sol.t, "p": sol.y[:3].T, "x": sol.y[13:21].T, "cd": None}


@pytest.mark.parametrize("name", ["tiltrotor", "tiltrotor-wobble"])
def test_gait_with_a_schedule_agrees_with_scipy(name):
    """Both coordinates on a Fourier schedule: the compiled adaptive run agrees with the
    independent solve_ivp run of the same loop over 8 s to 1e-9 relative in position,
    squared speeds and tilts (measured ~1e-12), and its coordinates follow the schedule to
    1e-10 of its amplitude
    (issue 22, item 2)."""
    sched = {"alternating_tilt": (0.0, 0.04), "alternating_thrust": (300.0, 0.0)}
    times = np.linspace(0.0, 8.0, 17)
    ref = _gait_reference(name, sched, 1.0, 8.0, times)
    res = tiltalloc.simulate(name, "gait", duration=8.0, overrides={
        **TIGHT, "sim.dt": 0.5, "gait.alternating_tilt_sin": "0.04",
        "gait.alternating_thrust_cos": "300"})
    assert res.ok, res.message
    assert np.allclose(res.t, times)
    p = np.column_stack([res[c] for c in "xyz"])
    rel = np.linalg.norm(p - ref["p"], axis=1) / np.maximum(np.linalg.norm(ref["p"], axis=1),
                                                            1e-3)
    assert rel.max() < 1e-9, rel
    om = res.omegas()
    x = np.concatenate([om * np.abs(om), res.tilts()], axis=1)
    for sl in (slice(0, 4), slice(4, 8)):
        rel = np.linalg.norm(x[:, sl] - ref["x"][:, sl], axis=1) / np.maximum(
            np.linalg.norm(ref["x"][:, sl], axis=1), 1e-3)
        assert rel.max() < 1e-9, rel
    c = _coords(res)
    t = res.t
    assert np.abs(c[:, 0] - 0.04 * np.sin(t)).max() < 1e-10 * 0.04
    assert np.abs(c[:, 1] - 300.0 * (np.cos(t) - 1.0)).max() < 1e-10 * 300.0


def _schedule_error(dt: float, t_end: float) -> float:
    """Largest |alternating tilt - schedule| of a fixed-step ode3 run (a fast schedule:
    period 0.05 s, so that the step's error shows above rounding)."""
    res = tiltalloc.simulate("tiltrotor", "gait", duration=t_end, overrides={
        "sim.method": "ode3", "sim.dt": dt, "gait.period": 0.05,
        "gait.alternating_tilt_sin": "0.01"})
    assert res.ok, res.message
    c = _coords(res)
    return float(np.abs(c[:, 0] - 0.01 * np.sin(TWO_PI / 0.05 * res.t)).max())


def test_gait_follows_a_schedule_to_ode3s_third_order():
    """ode3 at dt and dt/2 on a fast schedule: the coordinate's error falls by 2^3 = 8
    (between 6 and 10), the integrator's order (issue 22, item 2)."""
    e1 = _schedule_error(4e-5, 0.2)
    e2 = _schedule_error(2e-5, 0.2)
    assert 1e-12 < e2 < e1
    assert 6.0 < e1 / e2 < 10.0, (e1, e2)


def test_gait_honours_a_tilt_rate_bound_keeping_its_rows():
    """A tilt-rate bound the exact pinned solution would pass: the tilt rates stay inside
    it, the allocation reports at_bound, and the coordinates are still held (issue 22)."""
    free = tiltalloc.simulate("tiltrotor-wobble", "gait", duration=10.0)
    peak = float(np.abs(np.column_stack([free[f"dalpha{i}"] for i in range(1, 5)])).max())
    bound = 0.8 * peak
    res = tiltalloc.simulate("tiltrotor-wobble", "gait", duration=10.0,
                             overrides={"limits.tilt_rate": bound})
    rates = np.column_stack([res[f"dalpha{i}"] for i in range(1, 5)])
    assert np.abs(rates).max() <= bound * (1 + 1e-9)
    assert res.summary()["at_bound"] > 0
    c = _coords(res)
    assert np.abs(c[:, 0] - c[0, 0]).max() < 1e-8
    assert np.abs(c[:, 1] - c[0, 1]).max() < 1e-8 * W_HOVER


def _pinned_ratio(w, alpha) -> float:
    """sigma_min / sigma_max of the pinned system [J D; C D] (D = diag(w_hover, 1): the
    scenario's input weights; each C row scaled to unit norm), by numpy's SVD on
    reference3d's J (level: a rotation of J's force rows leaves its singular values)."""
    _, _, _, J = REF._affine(REF.tiltrotor(), np.eye(3), np.zeros(3), w, alpha)
    D = np.array([W_HOVER] * 4 + [1.0] * 4)
    Cs = C_DESIGN * D
    Cs /= np.linalg.norm(Cs, axis=1)[:, None]
    s = np.linalg.svd(np.vstack([J * D, Cs]), compute_uv=False)
    return float(s[-1] / s[0])


def test_gait_stops_singular_where_the_pinned_system_loses_rank():
    """An alternating tilt scheduled up to 0.6 rad worsens the pinned system's conditioning
    (8.2e-3 at hover); with allocator.rank_tol = 7e-3 the run stops 'singular' mid-way,
    saying when and at which coordinates, keeping its rows and its state -- and there the
    independent SVD ratio has just reached the tolerance (issue 22)."""
    tol = 7e-3
    res = tiltalloc.simulate("tiltrotor", "gait", duration=6.3, overrides={
        "allocator.rank_tol": tol, "gait.alternating_tilt_sin": "0.6"})
    assert res.status == "singular"
    assert 0.5 < res.stop_time < 6.3
    assert "pinned system" in res.message and f"{res.stop_time:.4g}" in res.message
    assert "alternating_tilt" in res.message and "alternating_thrust" in res.message
    s = res.final_state
    assert len(s) == 21 and res.t[-1] <= res.stop_time
    assert tol <= _pinned_ratio(s[13:17], s[17:21]) < 1.01 * tol
    assert _pinned_ratio(np.full(4, W_HOVER), np.zeros(4)) > tol


def test_gait_schedule_for_a_coordinate_the_geometry_lacks_is_refused(run_cli):
    rc, out, err = run_cli("simulate", "tiltrotor", "--allocator", "gait",
                           "--set", "gait.null1_cos=0.1", "--duration", "0.1")
    assert rc == 2 and "gait.null1" in err and err.count("\n") == 1


# --- item 4: compare and sweep on every 3-D scenario ------------------------------------

@pytest.mark.parametrize("name", ["tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble"])
def test_compare_gives_3d_verdicts(name, run_cli, tmp_path):
    """compare over 40 s: gait and nullspace track on every path; pinv drifts on the ellipse
    and under the wobble (its null-space coordinates move each period) and tracks on the
    level circle, the JSON carries the per-period drift (issue 22, item 4)."""
    js = tmp_path / "c.json"
    rc, out, err = run_cli("compare", name, "--allocators", "pinv,nullspace,qp,gait",
                           "--duration", "40", "--json", js)
    assert rc == 0, err
    rows = {r["allocator"]: r for r in json.loads(js.read_text())["rows"]}
    assert "null/period" in out
    for a in ("nullspace", "gait"):
        assert rows[a]["verdict"] == "tracks", rows[a]["reason"]
    assert rows["gait"]["null_drift"] < 1e-9
    want = "tracks" if name == "tiltrotor" else "drifts"
    assert rows["pinv"]["verdict"] == want, rows["pinv"]["reason"]


def test_sweep_runs_a_3d_scenario(tmp_path, run_cli):
    """A sweep over a 3-D key (the hold gain) with two allocators: one row per run, its
    null-space drift metric filled (issue 22, item 4)."""
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "tiltrotor-ellipse"\nallocators = ["pinv", "nullspace"]\n'
                    'duration = 20.0\n[grid]\n"controller.hold_gain" = [0.5, 2.0]\n')
    rc, out, err = run_cli("sweep", spec, "--out", tmp_path / "o", "--workers", "1")
    assert rc == 0, err
    import pyarrow.parquet as pq

    tab = pq.read_table(tmp_path / "o").to_pydict()
    assert len(tab["index"]) == 4
    assert set(tab["allocator"]) == {"pinv", "nullspace"}
    drift = np.array(tab["null_drift"], dtype=float)
    assert np.isfinite(drift).all()
    who = np.array(tab["allocator"])
    assert drift[who == "pinv"].min() > drift[who == "nullspace"].max()
    assert set(tab["verdict"]) <= {"tracks", "drifts"}


def test_sweep_refuses_a_key_of_the_planar_table_on_a_3d_scenario(tmp_path, run_cli):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "tiltrotor"\nallocators = ["pinv"]\n[grid]\n'
                    '"vehicle.theta" = [0.5]\n')
    rc, out, err = run_cli("sweep", spec, "--out", tmp_path / "o")
    assert rc == 2 and "vehicle.theta" in err and err.count("\n") == 1


# --- item 5: the report's 3-D section ------------------------------------------------------

_BUILD = """
import json, sys
from tiltalloc.reports import report as R
from tiltalloc.reports import pages as P
from tiltalloc.reports.vehicle3d import vehicle3d_pages
P.PAGE_FACTORIES[:] = [vehicle3d_pages]
info = R.build_report(sys.argv[1], quick=True)
json.dump({"pages": info.pages, "sections": [s.key for s in P.SECTIONS],
           "table": info.tables["vehicle3d-drift"]}, open(sys.argv[2], "w"))
"""


@pytest.mark.slow  # the quick 3-D section: 24 runs (12 of 300 s) and 6 figures, ~1 min
def test_the_report_has_the_3d_section_with_its_drift_table(tmp_path):
    """The report's 3-D section, built (quick) in a process of its own: a page per path and
    length, the drift table with every number it shows, and drift numbers that say what the
    runs do -- gait's coordinates still, pinv's alternating thrust falling on the ellipse
    (issue 22, item 5)."""
    import subprocess
    import sys

    import pypdf

    pdf, js = tmp_path / "r.pdf", tmp_path / "r.json"
    subprocess.run([sys.executable, "-c", _BUILD, str(pdf), str(js)], check=True,
                   timeout=1200)
    info = json.loads(js.read_text())
    sections = info["sections"]
    assert sections.index("vehicle3d") == sections.index("speed") - 1
    for sc in ("tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble"):
        for dur in (10, 300):
            assert f"{sc} over {dur} s" in info["pages"]
    text = " ".join(p.extract_text() for p in pypdf.PdfReader(pdf).pages)
    flat = " ".join(text.split())
    assert "The 3-D vehicle" in flat and "Drift per period over 300 s" in flat
    tab = info["table"]
    rows = {r["name"]: r for r in tab["rows"]}
    assert len(rows) == 12
    for cells in tab["cells"]:
        for cell in cells:
            assert " ".join(cell.split()) in flat, cell
    for sc in ("tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble"):
        g = rows[f"{sc} + gait"]
        assert abs(g["tilt_last"]) < 1e-12 and abs(g["thrust_last"]) < 1e-6
        assert g["verdict"] == "tracks"
    e = rows["tiltrotor-ellipse + pinv"]
    assert e["thrust_last"] < -5.0 and e["verdict"] == "drifts"
