"""A sweep directory is owned: one sweep process writes it at a time (a lock two real
processes contend for), a stale lock is taken over, and a sweep writes only among its own
files (a user's directory, a symbolic link, a bad part file are refused before any run)."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.analysis import sweep as S
from tiltalloc.analysis.sweep import owner

ENV = dict(os.environ)  # the installed tiltalloc (conftest: PYTHONSAFEPATH)

# 40 runs of a few hundred ms each: long enough for a second process to meet the first
SPEC = """
scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 60.0
[grid]
"controller.hold_gain" = { start = 0.5, stop = 2.0, num = 4 }
"vehicle.mass" = [0.9, 1.0, 1.1, 1.2, 1.3]
"""
SHORT = 'scenario = "fl3"\nallocators = ["pinv"]\nduration = 1.0\n'


def _sweep_proc(spec: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tiltalloc", "sweep", str(spec), "--out",
                             str(out), "--scheduler", "inprocess", "--batch-size", "2",
                             "--no-progress", *extra], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _each_row_once(out: Path, n_runs: int) -> None:
    idx = pq.read_table(out).column("index").to_pylist()
    assert sorted(idx) == list(range(n_runs)), (len(idx), n_runs)  # none twice, none lost


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _communicate(p: subprocess.Popen, timeout: float = 240.0) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait()
    return p.returncode, out, err


def test_two_sweeps_started_together_write_each_row_once(tmp_path):
    """Two ``sweep`` processes on one ``--out``, started at the same moment: one owns the
    directory and writes every row once; the other exits 2 with one line naming the owner."""
    spec = tmp_path / "long.toml"
    spec.write_text(SPEC)
    out = tmp_path / "r"
    procs = [_sweep_proc(spec, out), _sweep_proc(spec, out)]
    res = [_communicate(p) for p in procs]
    codes = sorted(rc for rc, _, _ in res)
    assert codes == [0, 2], res
    loser = next(r for r in res if r[0] == 2)
    line = _one_line(loser[2])
    assert "another sweep" in line and "pid" in line and str(out) in line, line
    _each_row_once(out, 40)
    assert not (out / owner.LOCK_NAME).exists()  # released at the end


def test_a_resume_while_the_sweep_runs_is_refused(tmp_path, run_cli):
    """A second process with ``--resume`` while the first is midway would run the rows the
    first has not written yet, twice; it is refused.  The first, killed by SIGKILL, leaves
    its lock behind: the next ``--resume`` takes it over, says so, and writes every row
    once."""
    spec = tmp_path / "long.toml"
    spec.write_text(SPEC.replace("duration = 60.0", "duration = 1500.0"))
    out = tmp_path / "r"
    first = _sweep_proc(spec, out)
    try:
        t0 = time.monotonic()
        while not list(out.glob("part-*.parquet")):
            assert first.poll() is None, first.communicate()
            assert time.monotonic() - t0 < 180, "no part written"
            time.sleep(0.05)
        rc, _, err = _communicate(_sweep_proc(spec, out, "--resume"))
        assert first.poll() is None  # the second ended while the first was midway
    finally:
        if first.poll() is None:
            os.killpg(first.pid, 9)
        first.wait()
    assert rc == 2, err
    assert f"pid {first.pid}" in _one_line(err)
    assert (out / owner.LOCK_NAME).exists()  # what the kill left
    rc, stdout, err = run_cli("sweep", spec, "--out", out, "--scheduler", "inprocess",
                              "--no-progress", "--resume")
    assert rc == 0, err
    assert "took over the lock" in _one_line(err) and f"pid {first.pid}" in err
    _each_row_once(out, 40)


def test_a_stale_lock_is_taken_over_with_a_message(tmp_path, capsys):
    """The lock of a process that died (its ``flock`` went with it) is taken over, saying
    whose it was."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "r"
    out.mkdir()
    (out / owner.LOCK_NAME).write_text(json.dumps(
        {"pid": dead.pid, "host": "elsewhere", "started": "2026-01-01T00:00:00Z"}))
    res = S.sweep(SHORT, out, scheduler="inprocess")
    assert res.complete
    err = capsys.readouterr().err
    assert "took over the lock" in err and f"pid {dead.pid}" in err
    assert not (out / owner.LOCK_NAME).exists()


def test_a_held_lock_refuses_a_second_writer(tmp_path, run_cli):
    spec = tmp_path / "s.toml"
    spec.write_text(SHORT)
    out = tmp_path / "r"
    out.mkdir()
    with owner.SweepLock(out):
        rc, _, err = run_cli("sweep", spec, "--out", out, "--no-progress")
        assert rc == 2
        assert f"pid {os.getpid()}" in _one_line(err)
        assert not list(out.glob("part-*"))


def test_a_users_directory_is_refused_before_any_run(tmp_path, run_cli):
    spec = tmp_path / "s.toml"
    spec.write_text(SHORT)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    for extra in ((), ("--resume",)):
        rc, _, err = run_cli("sweep", spec, "--out", out, "--no-progress", *extra)
        assert rc == 2
        assert "notes.txt" in _one_line(err) and "not a sweep" in err
    assert sorted(os.listdir(out)) == ["notes.txt"]  # nothing written among the user's files


def test_empty_out_is_refused_not_the_working_directory(tmp_path, run_cli, monkeypatch):
    spec = tmp_path / "s.toml"
    spec.write_text(SHORT)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    rc, _, err = run_cli("sweep", spec, "--out", "", "--no-progress")
    assert rc == 2 and "--out" in _one_line(err) and "empty" in err
    with pytest.raises(ConfigError, match="--out ''"):
        S.sweep(SHORT, "", scheduler="inprocess")
    assert os.listdir(cwd) == []


def test_out_symlink_and_file_are_refused(tmp_path, run_cli):
    spec = tmp_path / "s.toml"
    spec.write_text(SHORT)
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    rc, _, err = run_cli("sweep", spec, "--out", link, "--no-progress")
    assert rc == 2 and "symbolic link" in _one_line(err)
    assert os.listdir(real) == []
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = run_cli("sweep", spec, "--out", f, "--no-progress")
    assert rc == 2 and "is a file, not a directory" in _one_line(err)


@pytest.mark.parametrize("junk", ["not parquet", "foreign table", "index out of range"])
def test_resume_names_a_bad_part_file(tmp_path, run_cli, junk):
    import pyarrow as pa

    spec = tmp_path / "s.toml"
    spec.write_text(SHORT.replace('["pinv"]', '["pinv", "nullspace"]'))
    out = tmp_path / "r"
    rc, _, err = run_cli("sweep", spec, "--out", out, "--no-progress")
    assert rc == 0, err
    one = sorted(out.glob("part-*.parquet"))[0]
    bad = out / "part-000000007-000000007.parquet"
    if junk == "not parquet":
        bad.write_bytes(b"PAR1 this is not a parquet file")
    elif junk == "foreign table":
        pq.write_table(pa.table({"x": [1.0]}), bad)
    else:
        t = pq.read_table(one)
        t = t.set_column(0, "index", pa.array([7] * t.num_rows, pa.int64()))
        pq.write_table(t.slice(0, 1), bad)
    rc, _, err = run_cli("sweep", spec, "--out", out, "--no-progress", "--resume")
    assert rc == 2
    assert bad.name in _one_line(err), err


def test_an_unknown_plot_format_is_refused_before_any_run(tmp_path, run_cli):
    spec = tmp_path / "s.toml"
    spec.write_text(SHORT)
    out = tmp_path / "r"
    rc, _, err = run_cli("sweep", spec, "--out", out, "--plot", tmp_path / "x.xyz",
                         "--no-progress")
    assert rc == 2 and ".xyz" in _one_line(err) and ".png" in err
    assert not out.exists()


@pytest.mark.parametrize("kw", [{"workers": "2"}, {"batch_size": 2.0}, {"workers": True}])
def test_api_sweep_wrong_types_are_type_errors(tmp_path, kw):
    with pytest.raises(TypeError, match="expected an integer"):
        S.sweep(SHORT, tmp_path / "r", scheduler="inprocess", **kw)
