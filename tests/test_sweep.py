"""Sweeps: rows equal to single simulate calls, seeds, resume after SIGKILL, a real Dask
cluster with a worker killed midway, bad specs."""

import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis import sweep as S
from tiltalloc.cli import main

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ)  # the installed tiltalloc (conftest: PYTHONSAFEPATH, no source folder)

SPEC40 = """
scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 5.0
seed = 7
samples = 4
[set]
"limits.omega_min" = 0.0
[grid]
"vehicle.mass" = { start = 0.8, stop = 1.2, num = 5 }
[random]
"initial.position" = { uniform = [-2.0, 2.0], offset = true }
"initial.velocity" = { normal = [0.0, 0.5] }
"plant.saturation" = { choice = ["clip", "clamp"] }
"""


def _rows(path) -> dict[int, dict]:
    t = pq.read_table(path).sort_by("index")
    return {r["index"]: r for r in t.to_pylist()}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def sweep40(tmp_path_factory):
    out = tmp_path_factory.mktemp("s40") / "rows"
    return S.sweep(SPEC40, out, scheduler="inprocess", batch_size=7)


def test_40_rows_equal_40_simulate_calls(sweep40):
    res = sweep40
    assert res.complete and res.n_runs == 40
    rows = _rows(res.path)
    assert sorted(rows) == list(range(40))
    base = load_scenario("fl3").with_overrides({"limits.omega_min": 0.0})
    masses = [0.8, 0.9, 1.0, 1.1, 1.2]
    for i, r in rows.items():
        # the run's parameters, from the row alone
        assert r["allocator"] == ("pinv", "nullspace")[i % 2]
        assert r["vehicle.mass"] == pytest.approx(masses[(i // 2) // 4], abs=1e-12)
        assert all(abs(r[f"initial.position[{k}]"]) <= 2.0 for k in (0, 1))
        assert r["plant.saturation"] in ("clip", "clamp")
        ov = {"vehicle.mass": r["vehicle.mass"],
              "initial.position": [r["initial.position[0]"], r["initial.position[1]"]],
              "initial.velocity": [r["initial.velocity[0]"], r["initial.velocity[1]"]],
              "plant.saturation": r["plant.saturation"]}
        sim = simulate(base.with_overrides(ov), r["allocator"], duration=5.0)
        m = M.compute_metrics(sim)
        for col, _ in S.ROW_METRICS:
            if col == "ise":
                want = float(np.trapezoid(sim["err"] ** 2, sim["t"]))
            elif col == "status":
                want = str(m.status).lower()
            else:
                want = getattr(m, col)
            assert _same(r[col], want), (i, col, r[col], want)
    # wall-clock numbers are not in the rows
    assert not set(S.WALL_CLOCK_METRICS) & set(rows[0])
    # both allocators of one point share its draw (common random numbers)
    for i in range(0, 40, 2):
        assert rows[i]["initial.position[0]"] == rows[i + 1]["initial.position[0]"]
    # the draws differ between samples
    assert len({rows[i]["initial.position[0]"] for i in range(0, 8, 2)}) == 4


def test_same_seed_same_rows_whatever_the_workers(sweep40, tmp_path):
    two = S.sweep(SPEC40, tmp_path / "two", scheduler="local", workers=2, batch_size=3)
    assert "2 worker" in two.where and two.complete
    a, b = pq.read_table(sweep40.path).sort_by("index"), two.rows()
    assert a.equals(b)
    other = S.sweep(SPEC40.replace("seed = 7", "seed = 8"), tmp_path / "other",
                    scheduler="inprocess")
    c = other.rows()
    assert c.column("initial.position[0]").to_pylist() != \
        a.column("initial.position[0]").to_pylist()
    assert c.column("vehicle.mass").to_pylist() == a.column("vehicle.mass").to_pylist()


def test_summary_and_plot(sweep40, tmp_path):
    text = sweep40.summary()
    counts = sweep40.verdict_counts()
    assert sum(sum(c.values()) for c in counts.values()) == 40
    for name in ("pinv", "nullspace", "final_error", "verdicts"):
        assert name in text
    fe = sweep40.column("final_error")
    q = sweep40.quantiles()["pinv"]["final_error"]
    pinv = fe[np.arange(40) % 2 == 0]
    assert q[2] == pytest.approx(np.median(pinv[np.isfinite(pinv)]))
    fig = sweep40.plot()
    fig.savefig(tmp_path / "p.png")
    # the grid axis with its unit, the metric with its unit, one scale, a title
    axes = _check_figure(fig, 2)
    assert all(ax.get_xlabel() == "vehicle.mass [kg]" for ax in axes)
    assert all(ax.get_ylabel() == "final_error [m]" for ax in axes)
    xs = np.concatenate([ln.get_xdata() for ln in axes[0].lines])
    assert set(np.round(xs, 9)) == {0.8, 0.9, 1.0, 1.1, 1.2}


def _check_figure(fig, panels):
    """Every panel labelled on both axes, all panels on one scale, the figure titled."""
    axes = fig.axes[:panels]
    assert len(axes) == panels
    for ax in axes:
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip() and ax.get_title().strip()
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    assert fig.get_suptitle().strip()
    return axes


def test_plot_of_a_2d_grid_and_of_random_draws(tmp_path):
    grid2 = S.sweep('scenario = "fl3"\nallocators = ["pinv", "qp"]\nduration = 1.0\n[grid]\n'
                    '"vehicle.mass" = [0.9, 1.1]\n"limits.omega_min" = [0.0, 150.0, 190.0]\n',
                    tmp_path / "g2", scheduler="inprocess")
    fig = grid2.plot()
    axes = _check_figure(fig, 2)
    assert axes[0].get_ylabel() == "vehicle.mass [kg]"
    assert axes[0].get_xlabel() == "limits.omega_min [rad/s]"
    # one colour range for both panels, and a colour bar that names the metric
    meshes = [ax.collections[0] for ax in axes]
    assert len({m.norm.vmin for m in meshes}) == 1 and len({m.norm.vmax for m in meshes}) == 1
    assert fig.axes[2].get_ylabel() == "final_error [m]"
    rnd = S.sweep('scenario = "fl3"\nallocators = ["pinv", "nullspace"]\nduration = 1.0\n'
                  'samples = 6\n[random]\n"initial.position" = { uniform = [-1.0, 1.0], '
                  'offset = true }\n', tmp_path / "r", scheduler="inprocess")
    fig = rnd.plot("final_split")
    axes = _check_figure(fig, 2)
    assert axes[0].get_xlabel() == "final_split [rad]" and axes[0].get_ylabel() == "runs"
    # the same bins in both panels
    edges = [tuple(np.round([p.get_x() for p in ax.patches], 12)) for ax in axes]
    assert edges[0] == edges[1]


def _docs_spec() -> str:
    text = (ROOT / "docs" / "sweeps.md").read_text()
    return re.search(r"```toml\n(# gait-mass\.toml\n.*?)```", text, flags=re.S).group(1)


def test_the_docs_sweep_sweeps_a_key_that_matters(tmp_path):
    """The spec of docs/sweeps.md, with fewer draws: every grid value gives other rows, for
    each allocator (a key without effect in the loop gives the same rows at every value)."""
    text = _docs_spec().replace("samples = 500", "samples = 3")
    spec = S.load_spec(text)
    assert not set(spec.sets) & ({a.key for a in spec.grid} | {a.key for a in spec.random})
    res = S.sweep(text, tmp_path / "rows", scheduler="inprocess")
    assert res.complete
    (axis,) = spec.grid
    rows = res.rows().to_pylist()
    for name in spec.allocators:
        for k in range(3):  # the same draw at each grid value
            same_draw = [r for r in rows if r["allocator"] == name and r["point"] % 3 == k]
            assert len(same_draw) == len(axis.values)
            for m in ("final_error", "rms_error", "ise"):
                vals = [r[m] for r in same_draw]
                assert len(set(vals)) == len(vals), (name, k, m, vals)


LONG = """
scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 1500.0
[grid]
"controller.hold_gain" = { start = 0.5, stop = 2.0, num = 4 }
"vehicle.mass" = [0.9, 1.0, 1.1, 1.2, 1.3]
"""


def _kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)


def _wait_parts(out: Path, n: int, proc: subprocess.Popen, timeout: float = 90.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        k = len(list(out.glob("part-*.parquet")))
        if k >= n or proc.poll() is not None:
            return k
        time.sleep(0.05)
    raise AssertionError(f"no {n} parts after {timeout} s")


def _check_complete(out: Path, n_runs: int) -> None:
    t = pq.read_table(out)
    idx = t.column("index").to_pylist()
    assert len(idx) == n_runs and sorted(idx) == list(range(n_runs))  # no duplicate, none lost
    combos = set(zip(t.column("allocator").to_pylist(), t.column("vehicle.mass").to_pylist(),
                     t.column("controller.hold_gain").to_pylist(), strict=True))
    assert len(combos) == n_runs


def test_resume_after_sigkill(tmp_path, run_cli):
    """A sweep killed by SIGKILL (a process of its own) resumes, here through ``main()``, and
    writes every run once."""
    spec = tmp_path / "long.toml"
    spec.write_text(LONG)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "tiltalloc", "sweep", str(spec), "--out", str(out),
           "--batch-size", "2", "--no-progress"]
    p = subprocess.Popen(cmd + ["--scheduler", "inprocess"], env=ENV,
                         start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        k = _wait_parts(out, 3, p)
        assert p.poll() is None, p.communicate()  # still running: killed midway
    finally:
        _kill_group(p)
    k = len(list(out.glob("part-*.parquet")))
    assert 3 <= k < 20
    (out / ".part-x.tmp").write_bytes(b"half a file")  # what a kill mid-write leaves
    rc, stdout, stderr = run_cli(*cmd[3:], "--scheduler", "inprocess", "--resume")
    assert rc == 0, stderr
    assert f"40 of 40 runs written ({40 - 2 * k} new" in stdout
    assert not list(out.glob(".part-*"))
    _check_complete(out, 40)
    # once complete, resuming again runs nothing
    rc, stdout, _ = run_cli(*cmd[3:], "--resume")
    assert rc == 0 and "(0 new" in stdout
    _check_complete(out, 40)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1, all shut down after."""
    from distributed import Client

    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port),
                                      "--no-dashboard"], env=ENV, start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1",
                 "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"], env=ENV,
                start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(addr, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, procs
    finally:
        for p in procs:
            _kill_group(p)


@pytest.mark.slow  # a scheduler, two workers and a 1500-s sweep: 30-40 s
def test_real_cluster_survives_a_killed_worker(dask_cluster, tmp_path):
    addr, procs = dask_cluster
    spec = tmp_path / "long.toml"
    spec.write_text(LONG)
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", "sweep", str(spec), "--out",
                          str(out), "--scheduler", addr, "--batch-size", "2", "--no-progress"],
                         env=ENV, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        _wait_parts(out, 2, p)
        assert p.poll() is None  # midway
        os.kill(procs[1].pid, signal.SIGKILL)  # one worker dies with its batch in flight
        stdout, stderr = p.communicate(timeout=120)
    finally:
        _kill_group(p)
    assert procs[1].poll() is not None and procs[2].poll() is None
    assert p.returncode == 0, stderr
    assert "40 of 40 runs written" in stdout and addr in stdout
    _check_complete(out, 40)


@pytest.mark.parametrize("text, words", [
    ('scenario = "fl3"\nallocators = ["pinv"]\nsampels = 3\n', ["unknown key", "sampels"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\n[grid]\n"vehicle.mas" = [1.0]\n',
     ["unknown key", "vehicle.mas", "vehicle.mass"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\n[grid]\n"vehicle.mass" = []\n',
     ["no values", "vehicle.mass"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\n[grid]\n'
     '"vehicle.mass" = { start = 1.0, stop = 2.0, num = 0 }\n', ["num", ">= 1"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\nsamples = 2\n[random]\n'
     '"vehicle.mass" = { uniform = [1.0] }\n', ["uniform", "[lo, hi]"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\nsamples = 2\n[random]\n'
     '"initial.position" = { normal = [0.0, -1.0] }\n', ["normal", "std >= 0"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\nsamples = 2\n[random]\n'
     '"vehicle.mass" = { gauss = [1.0, 0.1] }\n', ["uniform, normal, choice"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\nsamples = 2\n[random]\n'
     '"vehicle.mass" = { uniform = [-1.0, 1.0] }\n', ["vehicle.mass", "> 0"]),
    ('scenario = "fl3"\nallocators = ["pinv"]\n[random]\n'
     '"vehicle.mass" = { uniform = [0.9, 1.1] }\n', ["samples"]),
    ('scenario = "fl3"\nallocators = ["pinv", "nope"]\n', ["nope", "available"]),
    # a key set and swept or drawn: the axis would replace the set value
    ('scenario = "fl3"\nallocators = ["pinv"]\n[set]\n"vehicle.mass" = 1.0\n[grid]\n'
     '"vehicle.mass" = [0.9, 1.1]\n', ["vehicle.mass", "[set]", "give it once"]),
    ('scenario = "gait"\nallocators = ["pinv"]\nsamples = 2\n[set]\n"plant.saturation" = "clip"\n'
     '[random]\n"plant.saturation" = { choice = ["clip", "clamp"] }\n',
     ["plant.saturation", "[set]", "give it once"]),
])
def test_bad_spec_exits_2_with_one_line(tmp_path, capsys, text, words):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not list((tmp_path / "o").glob("part-*"))


def test_unreachable_scheduler_exits_2_in_time(tmp_path, capsys, monkeypatch):
    from tiltalloc.alloc import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT", 1.5)  # where the engine reads it
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "fl3"\nallocators = ["pinv"]\n')
    addr = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--scheduler", addr]) == 2
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and addr in err[0] and "cannot reach" in err[0]


def test_unwritable_out_exits_2(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "fl3"\nallocators = ["pinv"]\n')
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["sweep", str(spec), "--out", str(blocker / "sub"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write" in err[0] and "--out" in err[0]


def test_existing_sweep_needs_resume_and_the_same_spec(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "fl3"\nallocators = ["pinv"]\nduration = 1.0\n')
    out = str(tmp_path / "o")
    assert main(["sweep", str(spec), "--out", out, "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", out, "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    spec.write_text('scenario = "fl3"\nallocators = ["pinv"]\nduration = 2.0\n')
    assert main(["sweep", str(spec), "--out", out, "--resume", "--no-progress"]) == 2
    assert "duration" in capsys.readouterr().err


def test_api_name():
    import tiltalloc

    assert tiltalloc.sweep is S.sweep


def test_scenario_path_relative_to_the_spec_and_duration_axis(tmp_path):
    d = tmp_path / "specs"
    d.mkdir()
    (d / "my.toml").write_text((ROOT / "alloc" / "scenarios" / "fl3.toml").read_text()
                               .replace('name = "fl3"', 'name = "mine"'))
    (d / "s.toml").write_text('scenario = "my.toml"\nallocators = ["pinv"]\n'
                              '[grid]\n"sim.duration" = [1.0, 2.5]\n')
    res = S.sweep(d / "s.toml", tmp_path / "o", scheduler="inprocess")
    t = res.rows()
    assert t.column("duration").to_pylist() == [1.0, 2.5]  # the axis sets the run's length
    # a grid over the allocator's name is refused: that is what allocators = [...] is for
    (d / "b.toml").write_text('scenario = "fl3"\nallocators = ["pinv"]\n'
                              '[grid]\n"allocator.name" = ["pinv", "qp"]\n')
    with pytest.raises(ConfigError, match="allocators"):
        S.load_spec(d / "b.toml")
