"""Issue 12: nothing lost, nothing replaced, no traceback; scenario files that cannot lie.

Each test is named after the behaviour it checks; its docstring names the defect of issue 12
(the reliability round) it pins (``D5b`` = item 5, second bullet of the issue).  Each runs
the command the issue shows, in this process through ``main()`` (the ``run_cli`` fixture),
or in a new process where the defect is about the process: signals, a broken pipe, imports,
the environment it starts in.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from _procs import default_signals
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ)  # the installed tiltalloc (conftest: PYTHONSAFEPATH, no source folder)
ENV.pop("SOURCE_DATE_EPOCH", None)


def run(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "tiltalloc", *args], capture_output=True,
                          text=True, env=env or ENV, cwd=kw.pop("cwd", REPO), **kw)


def one_line_error(rc, err, *words, status=2):
    assert rc == status, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# -- 1: the numba cache ------------------------------------------------------------------

def _copy_package(dst: Path) -> Path:
    """A non-editable, read-only copy of the package: tiltalloc/ with the layers inside, as
    setuptools' package-dir installs them."""
    pkg = dst / "tiltalloc"
    shutil.copytree(REPO / "tiltalloc", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for layer in ("alloc", "analysis", "reports"):
        shutil.copytree(REPO / layer, pkg / layer, ignore=shutil.ignore_patterns(
            "__pycache__", "*.nbi", "*.nbc"))
    for p in [dst, *dst.rglob("*")]:
        p.chmod(0o555 if p.is_dir() else 0o444)
    return dst


@pytest.mark.slow  # compiles every kernel from nothing in new processes
def test_a_read_only_install_without_a_cache_directory_runs():
    """`tiltalloc --help` and a run, with neither the package directory nor a user cache
    directory writable (HOME=/nonexistent, NUMBA_CACHE_DIR unwritable).

    Issue 12 (the reliability round), D1."""
    root = Path(tempfile.mkdtemp(prefix="tiltalloc-ro-"))
    try:
        os.chmod(root, 0o755)
        site = _copy_package(root / "site")
        blocked = root / "blocked"
        blocked.mkdir(mode=0o555)
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA")}
        env.update(HOME="/nonexistent", PYTHONPATH=str(site), NUMBA_CACHE_DIR=str(blocked / "x"),
                   XDG_CACHE_HOME=str(blocked / "y"), TMPDIR=str(root))
        prefix = []
        if os.geteuid() == 0:  # root writes anywhere: run as nobody, as the issue did
            setpriv = shutil.which("setpriv")
            if setpriv is None:
                pytest.skip("setpriv is needed to drop root")
            prefix = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
            probe = subprocess.run(prefix + [sys.executable, "-c", "import numba"], env=env,
                                   capture_output=True, cwd=root)
            if probe.returncode != 0:
                pytest.skip("this interpreter cannot be run by uid 65534")
        for args in (["--help"], ["simulate", "fl3", "--duration", "0.05", "--no-progress"]):
            p = subprocess.run(prefix + [sys.executable, "-m", "tiltalloc", *args], env=env,
                               capture_output=True, text=True, cwd=root, timeout=600)
            assert p.returncode == 0, p.stderr
            assert "Traceback" not in p.stderr
            warnings = [ln for ln in p.stderr.splitlines() if "cache" in ln]
            assert len(warnings) <= 1, p.stderr
    finally:
        for p in [root, *root.rglob("*")]:
            with contextlib.suppress(OSError):
                p.chmod(0o755 if p.is_dir() else 0o644)
        shutil.rmtree(root, ignore_errors=True)


_NO_LOCATOR = """
import sys
import numba.core.caching as c
# what numba finds when neither the package directory nor a user cache directory can be
# written (numba then raises "cannot cache function ...: no locator available"): only the
# NUMBA_CACHE_DIR locator is left, and NUMBA_CACHE_DIR is unset ({keep}), or none at all
c.CacheImpl._locator_classes = [c.UserProvidedCacheLocator] if {keep} else []
from tiltalloc.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow  # compiles every kernel from nothing in new processes
@pytest.mark.parametrize("keep", [True, False], ids=["temporary-cache", "uncached"])
def test_without_a_numba_cache_locator_it_warns_once_and_runs(tmp_path, keep):
    """The same situation made in-process, so that it also runs where the tests run as root
    (root can write a read-only directory): the toolkit warns once and runs.

    Issue 12 (the reliability round), D1."""
    env = {k: v for k, v in ENV.items() if not k.startswith("NUMBA")}
    env["TMPDIR"] = str(tmp_path)
    for args in (["--help"], ["simulate", "fl3", "--duration", "0.05", "--no-progress"]):
        p = subprocess.run([sys.executable, "-c", _NO_LOCATOR.format(keep=keep), *args],
                           env=env, capture_output=True, text=True, cwd=tmp_path, timeout=900)
        assert p.returncode == 0, p.stderr
        lines = p.stderr.strip().splitlines()
        if args == ["--help"]:  # help compiles nothing (imports on demand): at most the line
            assert len(lines) <= 1 and all("numba cache" in ln for ln in lines), p.stderr
        else:
            assert len(lines) == 1 and "numba cache" in lines[0], p.stderr
    if keep:
        assert any(tmp_path.glob("tiltalloc-numba-*/**/*.nbi"))


# -- 2, 10a: output paths are checked before any run and only regular files replaced --------

def _device(d: Path, name: str = "null") -> str:
    """A character device like /dev/null (or, without root, a FIFO) made in ``d``: the
    tests never point a writer at the real /dev/null -- the defect replaced it."""
    path = d / name
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except (PermissionError, AttributeError):
        os.mkfifo(path)
    return str(path)


def test_report_out_refuses_a_device_and_a_symlink(tmp_path, run_cli):
    """`report --out` refuses a device and a symbolic link, and leaves both as they were.
    Issue 12 (the reliability round), D2."""
    target = tmp_path / "real.pdf"
    target.write_bytes(b"keep me")
    link = tmp_path / "link.pdf"
    link.symlink_to(target)
    dev = _device(tmp_path)
    for out, what in ((dev, "not a regular file"), (str(link), "symbolic link")):
        rc, _, err = run_cli("report", "--quick", "--out", out)
        one_line_error(rc, err, "cannot write", what)
    assert link.is_symlink() and target.read_bytes() == b"keep me"
    assert not stat.S_ISREG(os.lstat(dev).st_mode)


@pytest.mark.parametrize("make, what", [
    (lambda d: str(d), "directory"),
    (lambda d: _device(d, "full"), "not a regular file"),
    (lambda d: "/proc/x", "cannot write"),
    (lambda d: str(d / ("n" * 300 + ".csv")), "too long"),
])
@pytest.mark.parametrize("cmd", [
    ["simulate", "fl3", "--duration", "0.05", "--csv"],
    ["simulate", "fl3", "--duration", "0.05", "--json"],
    ["analyze", "fl3", "--json"],
    ["compare", "fl3", "--allocators", "pinv", "--duration", "0.05", "--json"],
    ["report", "--quick", "--out"],
])
def test_every_output_path_is_checked_before_any_run(tmp_path, cmd, make, what, run_cli):
    """A directory, a device, an unwritable or too long path is refused before anything runs.
    Issue 12 (the reliability round), D10a."""
    rc, out, err = run_cli(*cmd, make(tmp_path))
    one_line_error(rc, err, "cannot write", what)
    assert out == ""  # nothing ran


def test_a_failed_csv_write_still_writes_the_json(tmp_path, monkeypatch, run_cli):
    """A CSV that cannot be written (full disk) is reported, and the JSON is still written.
    Issue 12 (the reliability round), D10b."""
    from tiltalloc.alloc.simulator import result

    def broken(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(result.SimulationResult, "to_csv", broken)
    rc, out, err = run_cli("simulate", "fl3", "--duration", "0.1", "--no-progress",
                           "--csv", str(tmp_path / "a.csv"), "--json", str(tmp_path / "a.json"))
    assert rc == 1 and "No space left" in err and "Traceback" not in err
    assert not (tmp_path / "a.csv").exists()
    assert json.loads((tmp_path / "a.json").read_text())["summary"]["status"] == "ok"


def test_the_same_path_for_csv_and_json_is_bad_input(tmp_path, run_cli):
    """`--csv` and `--json` naming one file is bad input, and nothing is written.
    Issue 12 (the reliability round), D10c."""
    p = tmp_path / "same"
    rc, out, err = run_cli("simulate", "fl3", "--duration", "0.05", "--csv", str(p),
                           "--json", str(tmp_path / "." / "same"))
    one_line_error(rc, err, "same file")
    assert out == "" and not p.exists()


# -- 3, 4, 9: signals and atomic writes ---------------------------------------------------

# /proc/PID/task/TID/children (Linux >= 3.5 with CONFIG_PROC_CHILDREN) names each thread's
# children; without it every process's stat is read, once per level of the tree, and
# _signal_during polls 5 times a second (that scan took ~9 s of CPU in one report test)
_CHILDREN_FILES = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists()


def _children(pid: int) -> list[int]:
    kids: list[int] = []
    if _CHILDREN_FILES:
        try:
            tasks = os.listdir(f"/proc/{pid}/task")
        except OSError:
            return kids
        for t in tasks:
            with contextlib.suppress(OSError):
                kids += [int(k) for k in
                         Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
        return kids
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(d.name))
    return kids


def _descendants(pid: int) -> list[int]:
    kids = _children(pid)
    return kids + [g for k in kids for g in _descendants(k)]


def _signal_during(args, sig, wait_for, timeout=240):
    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", *args], env=ENV, cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=default_signals)
    t0 = time.monotonic()
    kids: list[int] = []
    while time.monotonic() - t0 < timeout and p.poll() is None:
        kids = _descendants(p.pid)
        if wait_for(kids, time.monotonic() - t0):
            break
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()
    os.kill(p.pid, sig)
    try:
        out, err = p.communicate(timeout=240)
    except subprocess.TimeoutExpired:  # leave nothing running, then fail
        for k in [*_descendants(p.pid), p.pid]:
            with contextlib.suppress(OSError):
                os.kill(k, signal.SIGKILL)
        p.communicate()
        raise
    time.sleep(1.0)
    left = [k for k in kids if Path(f"/proc/{k}").exists()
            and "Z" not in Path(f"/proc/{k}/stat").read_text().rsplit(")", 1)[1][:3]]
    return p.returncode, out, err, left


@pytest.mark.slow
@pytest.mark.xdist_group("signals")  # see test_signals.py
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("cmd", ["compare", "report"])
def test_a_signal_stops_the_workers_and_leaves_complete_or_no_output(tmp_path, sig, cmd):
    """SIGTERM behaves as SIGINT: exit 143/130, one line, no worker left, no output.
    Issue 12 (the reliability round), D3 and D9a."""
    out = tmp_path / ("t.json" if cmd == "compare" else "r.pdf")
    if cmd == "compare":
        args = ["compare", "fl3", "--allocators", "pinv,qp,nullspace", "--duration", "200000",
                "--json", str(out), "--no-progress"]
    else:
        args = ["report", "--quick", "--out", str(out)]
    # mid-run: the quick report takes about 7 s here, so it is signalled at 3 s, with its
    # workers up (a signal after it finished would meet the restored default handler)
    after = 6 if cmd == "compare" else 3
    rc, _, err, left = _signal_during(args, sig, lambda kids, t: len(kids) >= 1 and t > after)
    assert rc == 128 + sig, err
    assert err.strip().splitlines() == ["tiltalloc: interrupted"], err
    assert left == []
    # complete or absent: a signal that came after the PDF was in place leaves it whole
    assert [p.name for p in tmp_path.iterdir()] in ([], [out.name])
    if out.exists():
        data = out.read_bytes()
        assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")


@pytest.mark.slow
@pytest.mark.xdist_group("signals")  # see test_signals.py
def test_an_interrupt_in_the_report_pdf_phase_is_not_lost(tmp_path):
    """SIGINT once the simulations are done (their workers gone): the PDF phase.  Before,
    it was sometimes swallowed (exit 0) or ended in a zlib.error traceback.

    Issue 12 (the reliability round), D9a."""
    out = tmp_path / "r.pdf"
    seen = {"kids": False}

    def pdf_phase(kids, t):
        seen["kids"] = seen["kids"] or bool(kids)
        return seen["kids"] and not kids

    rc, _, err, left = _signal_during(["report", "--quick", "--out", str(out)], signal.SIGINT,
                                      pdf_phase)
    assert rc == 130, err
    assert err.strip().splitlines() == ["tiltalloc: interrupted"], err
    assert not out.exists() and not list(tmp_path.iterdir()) and left == []


@pytest.mark.slow
@pytest.mark.xdist_group("signals")  # see test_signals.py
def test_sigterm_during_a_csv_write_leaves_the_old_file_whole(tmp_path):
    """SIGTERM while a 2e6-row CSV is written: the old file stays whole, no temp left.
    Issue 12 (the reliability round), D4."""
    out = tmp_path / "big.csv"
    out.write_text("old\n")
    args = ["simulate", "fl3", "--duration", "20000", "--every", "1", "--csv", str(out),
            "--no-progress"]

    def writing(kids, t):
        return any(p.name.startswith(".big.csv") for p in tmp_path.iterdir())

    rc, stdout, err, _ = _signal_during(args, signal.SIGTERM, writing)
    assert rc == 143 and "Traceback" not in err
    assert out.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["big.csv"]


def test_a_full_disk_leaves_the_old_file_and_no_partial_one(tmp_path, monkeypatch, run_cli):
    """A full disk at the final rename: the old file stays, no temporary is left.
    Issue 12 (the reliability round), D4."""
    from tiltalloc.alloc import io as aio

    target = tmp_path / "run.csv"
    target.write_text("previous\n")
    def fake_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(aio.os, "replace", fake_replace)
    rc, out, err = run_cli("simulate", "fl3", "--duration", "0.1", "--no-progress",
                           "--csv", str(target))
    assert rc == 1 and "No space left on device" in err and "Traceback" not in err
    assert target.read_text() == "previous\n"
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]


def test_a_sigint_that_osqp_swallows_is_an_interrupt():
    """OSQP catches SIGINT during its solve and returns OSQP_SIGINT: that must interrupt.
    Issue 12 (the reliability round), D9b."""
    osqp = pytest.importorskip("osqp")
    # the premise, on OSQP itself: a SIGINT during a long solve gives no KeyboardInterrupt,
    # only the status "interrupted"
    import threading

    import scipy.sparse as sp

    from tiltalloc.alloc.allocators import make_allocator
    from tiltalloc.alloc.allocators.base import AllocationProblem

    n = 2000
    M = sp.random(n, n, density=0.01, random_state=0, format="csc")
    A = sp.random(2 * n, n, density=0.01, random_state=1, format="csc")
    solver = osqp.OSQP()
    solver.setup((M @ M.T + sp.eye(n)).tocsc(), np.ones(n), A, -np.ones(2 * n),
                 np.ones(2 * n), verbose=False, max_iter=10**7, eps_abs=1e-14, eps_rel=1e-14,
                 polishing=False)
    threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    try:
        r = solver.solve(raise_error=False)
    except KeyboardInterrupt:  # pragma: no cover - an OSQP that lets it through
        r = None
    if r is not None:
        assert r.info.status_val == osqp.SolverStatus.OSQP_SIGINT

    alloc = make_allocator("qp-osqp", loop="fl3")
    prob = AllocationProblem(np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 2.0]]),
                             np.array([1.0, 2.0]), np.zeros(3), np.full(3, 5.0), np.zeros(3))
    alloc.allocate(prob)
    # the solve as OSQP reports an interrupt it swallowed
    real = osqp.OSQP.solve

    def interrupted(self, *a, **k):
        res = real(self, *a, **k)
        res.info.status_val = osqp.SolverStatus.OSQP_SIGINT
        return res

    osqp.OSQP.solve = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            alloc.allocate(prob)
    finally:
        osqp.OSQP.solve = real


# -- 5: overflows and unbounded work ------------------------------------------------------

@pytest.mark.parametrize("args", [
    ["--duration", "1e308"], ["--dt", "1e-320"], ["--every", "99999999999999999999"],
    ["--set", "sim.every=1e20"], ["--set", "sim.every=99999999999999999999"],
])
def test_overflowing_numbers_are_bad_input_or_run(args, run_cli):
    """Numbers that overflow (a huge duration, a subnormal step, a huge --every) are a
    one-line error, or run.
    Issue 12 (the reliability round), D5a."""
    rc, out, err = run_cli("simulate", "fl3", "--no-progress", "--duration", "0.05", *args)
    if rc == 0:
        assert "every" in " ".join(args)  # a huge --every records the first and last rows
    else:
        one_line_error(rc, err)


def test_more_than_1e9_steps_is_bad_input(run_cli):
    """A run of more than 1e9 steps is bad input naming --duration or --dt.
    Issue 12 (the reliability round), D5b."""
    rc, out, err = run_cli("simulate", "fl3", "--dt", "1e-9", "--duration", "1e6")
    line = one_line_error(rc, err, "1e+15 steps", "1e+09")
    assert "--duration" in line or "--dt" in line


def test_too_many_recorded_rows_is_bad_input(run_cli):
    """A run recording too many rows is bad input naming --every, before anything runs.
    Issue 12 (the reliability round), D5c."""
    rc, out, err = run_cli("simulate", "fl3", "--duration", "1e7", "--every", "1")
    line = one_line_error(rc, err, "rows")
    assert "--every" in line and out == ""


# -- 6: zero thrust -----------------------------------------------------------------------

@pytest.mark.parametrize("allocator", ["pinv", "wpinv", "nullspace", "qp", "rpi", "gait",
                                       "qp-osqp", "user"])
def test_zero_effectiveness_is_singular_for_every_allocator(allocator, run_cli):
    """Zero thrust (omega = 0) stops the run as singular at t = 0 for every allocator, a user's too.
    Issue 12 (the reliability round), D6."""
    from tiltalloc.alloc import simulate
    from tiltalloc.alloc.allocators import AllocationResult, Allocator

    class Lstsq(Allocator):
        name = "lstsq"

        def allocate(self, p):
            return AllocationResult(np.linalg.lstsq(p.B, p.nu, rcond=None)[0], 0)

    alloc = Lstsq() if allocator == "user" else allocator
    res = simulate("fl3", alloc, duration=1.0, overrides={"initial.omega": [0.0, 0.0]})
    assert res.status == "singular" and res.stop_time == 0.0
    rc, out, err = run_cli("simulate", "fl3", "--allocator",
                           "pinv" if allocator == "user" else allocator, "--set",
                           "initial.omega=0,0", "--duration", "1", "--no-progress")
    assert rc == 1 and "singular" in err


# -- 8: the API never silently runs something else ----------------------------------------

def test_a_wrong_allocator_argument_or_a_taken_name_is_refused():
    """simulate refuses a non-allocator; register refuses a taken name unless replace=True.
    Issue 12 (the reliability round), D8."""
    import tiltalloc
    from tiltalloc.alloc.allocators import Allocator, available_allocators, register, unregister
    from tiltalloc.alloc.allocators.builtin import Pinv

    for bad in (123, ["qp"], Allocator, Pinv):
        with pytest.raises(TypeError, match="Allocator"):
            tiltalloc.simulate("fl3", bad, duration=0.05)
    with pytest.raises(ValueError, match="pinv"):
        register("pinv")(Pinv)
    assert available_allocators().count("pinv") == 1

    class Mine(Pinv):
        description = "a copy"

    register("reliability-mine")(Mine)
    with pytest.raises(ValueError):
        register("reliability-mine")(Pinv)
    register("reliability-mine", replace=True)(Mine)
    unregister("reliability-mine")
    assert "reliability-mine" not in available_allocators()


# -- 7: non-finite runs -------------------------------------------------------------------

def test_a_nonfinite_run_writes_no_nan(tmp_path, run_cli):
    """A run whose state overflows stops with status nonfinite, and no NaN reaches stdout,
    CSV or JSON.
    Issue 12 (the reliability round), D7."""
    csv_p, json_p = tmp_path / "nf.csv", tmp_path / "nf.json"
    rc, out, err = run_cli("simulate", "fl3", "--set", "initial.omega=1e200,1e200", "--duration",
                           "1", "--csv", str(csv_p), "--json", str(json_p), "--no-progress")
    assert rc == 1
    # 7c: no nan on stdout, no numpy warning
    assert "nan" not in out.lower() and "RuntimeWarning" not in err
    assert err.strip().splitlines()[-1].startswith("tiltalloc: run stopped")
    assert "non-finite" in err
    # 7a: every CSV field a finite number; the stop row (if any) has a stopping status
    rows = list(csv.reader(csv_p.open()))
    assert all(math.isfinite(float(v)) for r in rows[1:] for v in r)
    # 7b: no null/"inf" inside the numeric arrays; the cause in the summary
    d = json.loads(json_p.read_text())
    assert d["summary"]["status"] == "nonfinite" and "non-finite" in d["summary"]["message"]
    for col, vals in d["data"].items():
        assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals), col
    assert d["parameters"]["limits.omega_max"] == "inf"  # unset limits as documented


def test_the_stop_row_is_the_last_finite_state():
    """A run that blows up keeps its rows up to the last finite state.
    Issue 12 (the reliability round), D7."""
    from tiltalloc.alloc import simulate
    from tiltalloc.alloc.allocators import AllocationResult, Allocator

    class Blows(Allocator):
        """The pseudo-inverse, then from t = 0.5 s a huge (finite) input: the state
        overflows within a step or two."""

        name = "blows"

        def allocate(self, p):
            u = np.linalg.pinv(p.B) @ p.nu
            return AllocationResult(u if p.t < 0.5 else np.full(p.n, 1e300), 0)

    res = simulate("fl3", Blows(), duration=2.0, every=1)
    assert res.status == "nonfinite" and 0.5 <= res.stop_time < 0.6
    assert len(res.data) >= 50
    assert np.all(np.isfinite(res.data))
    assert res["t"][-1] <= res.stop_time
    s = res.summary()
    assert all(v is None or not isinstance(v, float) or math.isfinite(v) for v in s.values())


# -- 11, 13, 14: scenario files and messages ----------------------------------------------

FL3_MIN = 'base = "fl3"\n'


@pytest.mark.parametrize("content, what", [
    (b"\x00\x01\xff\xfe binary", "not UTF-8"),
    ("name = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    (b'base = "fl3"\nvehicle = 3\n', "vehicle"),
    (b'base = "fl3"\nloop = [1, 2]\n', "loop"),
    (b'name = "x"\nloop = [1, 2]\n[vehicle]\nmass = 1.0\n', "loop"),
    (b'base = "fl3"\nmas = 3\n', "did you mean"),
    (b'base = "fl3"\n[vehicel]\nmass = 2.0\n', "did you mean [vehicle]"),
    (b'base = "fl3"\n[vehicle]\nmas = 2.0\n', "did you mean vehicle.mass"),
    (b'loop = "fl3"\n', "lacks"),
    (b"[[vehicle]]\nmass = 1\n", "vehicle"),
    (b"x = [1, 'a'\n", "not valid TOML"),
])
def test_a_bad_scenario_file_is_a_one_line_error(tmp_path, content, what, run_cli):
    """A scenario file that is binary, malformed or misspelt is a one-line error naming the problem.
    Issue 12 (the reliability round), D11 and D13."""
    f = tmp_path / "s.toml"
    f.write_bytes(content)
    rc, out, err = run_cli("simulate", str(f), "--duration", "0.05", "--no-progress")
    one_line_error(rc, err, what)


def test_an_unreadable_file_is_refused_and_a_missing_name_is_the_stem(tmp_path, run_cli):
    """A file without a name takes its stem; a directory or an unreadable file cannot be read.
    Issue 12 (the reliability round), D11."""
    f = tmp_path / "mine.toml"
    f.write_text(FL3_MIN + "[vehicle]\nmass = 2.0\n")
    rc, out, err = run_cli("simulate", str(f), "--duration", "0.05", "--no-progress")
    assert rc == 0 and out.startswith("mine + pinv"), err  # the name defaults to the stem
    d = tmp_path / "dir.toml"
    d.mkdir()
    one_line_error(*run_cli("simulate", str(d))[::2], "cannot read")
    if os.geteuid() != 0:
        f.chmod(0)
        one_line_error(*run_cli("simulate", str(f))[::2], "cannot read")


def test_a_scenario_file_gives_only_what_differs_and_show_round_trips(tmp_path, run_cli):
    """A file overrides only what it names, and `scenarios --show` writes a file that loads
    back the same.
    Issue 12 (the reliability round), D13."""
    from tiltalloc.alloc import load_scenario

    f = tmp_path / "heavy.toml"
    f.write_text(FL3_MIN + 'name = "heavy"\n[vehicle]\nmass = 2.0\n')
    sc = load_scenario(f)
    assert sc.get("vehicle.mass") == 2.0 and sc.get("vehicle.k_f") == 0.001
    from tiltalloc.alloc.scenario import builtin_scenarios

    for name in [*builtin_scenarios(), str(f)]:
        rc, out, err = run_cli("scenarios", "--show", name)
        assert rc == 0, err
        g = tmp_path / "shown.toml"
        g.write_text(out)
        back = load_scenario(g)
        assert back.data == load_scenario(name).data


def test_a_nan_input_is_named(run_cli):
    """A NaN input is named as not finite. Issue 12 (the reliability round), D14a."""
    rc, out, err = run_cli("simulate", "fl3", "--set", "initial.omega=nan,nan")
    one_line_error(rc, err, "nan", "finite")


def test_the_theta_bound_is_shown_exactly(run_cli):
    """The bound on vehicle.theta is shown to full precision, and a value just below it runs.
    Issue 12 (the reliability round), D14b."""
    rc, out, err = run_cli("simulate", "fl3", "--set", "vehicle.theta=1.5708")
    line = one_line_error(rc, err, "vehicle.theta")
    assert "<= 1.5708" not in line and "1.5707963" in line
    rc, out, err = run_cli("simulate", "fl3", "--set", "vehicle.theta=1.5707", "--duration",
                           "0.02", "--no-progress")
    assert rc in (0, 1) and "Traceback" not in err


def test_a_missing_toml_file_says_it_does_not_exist(tmp_path, run_cli):
    """A missing .toml file is reported as missing, not as an unknown scenario.
    Issue 12 (the reliability round), D14c."""
    rc, out, err = run_cli("simulate", str(tmp_path / "nope.toml"))
    line = one_line_error(rc, err, "does not exist")
    assert "unknown scenario" not in line


def test_an_analyze_failure_says_why(monkeypatch, run_cli):
    """An analysis that fails says which one and why, exit status 1.
    Issue 12 (the reliability round), D14d."""
    from tiltalloc.alloc.errors import SimulationError
    from tiltalloc.analysis import cli as acli

    def fake(sc, *a, **k):
        return {"linear": None, "saturation": None,
                "drift": SimulationError("run stopped at t = 3 s: singular")}

    monkeypatch.setattr(acli, "analyze", fake)
    monkeypatch.setattr(acli, "format_summary", lambda r: "summary")
    rc, out, err = run_cli("analyze", "fl3")
    one_line_error(rc, err, "drift", "singular", status=1)


@pytest.mark.parametrize("bad, what", [
    (lambda p: None, "returned None"),
    (lambda p: __import__("tiltalloc").AllocationResult(np.zeros(p.n), 7), "status 7"),
    (lambda p: __import__("tiltalloc").AllocationResult(np.zeros(p.n + 1), 0), "shape"),
    (lambda p: __import__("tiltalloc").AllocationResult(np.full(p.n, np.nan), 0), "finite"),
    (lambda p: 1 / 0, "ZeroDivisionError"),
])
def test_a_bad_allocator_result_is_a_fallback_naming_the_method(bad, what):
    """An allocator returning None, a bad status, a wrong shape, NaN or raising is named in
    the fallback message.
    Issue 12 (the reliability round), D14e."""
    from tiltalloc.alloc import simulate
    from tiltalloc.alloc.allocators import Allocator

    class Broken(Allocator):
        name = "broken"

        def allocate(self, p):
            return bad(p)

    res = simulate("fl3", Broken(), duration=0.05)
    s = res.summary()
    assert "broken" in res.message and what in res.message and res.status != "interrupted"
    if what == "finite":  # never integrated: a non-finite input stops the run
        assert res.status == "nonfinite" and res.stop_time == 0.0
        return
    assert s["fallbacks"] == s["allocations"] > 0
    assert res.status in ("ok", "singular")


def test_scenarios_does_not_call_allocator_name_a_number(run_cli):
    """`scenarios` does not list allocator.name as a number.
    Issue 12 (the reliability round), D14f."""
    rc, out, err = run_cli("scenarios")
    line = next(ln for ln in out.splitlines() if "allocator.name" in ln)
    assert "a number" not in line


def test_long_values_are_not_echoed_whole(run_cli):
    """A 100 000-character value is not echoed whole in the error line.
    Issue 12 (the reliability round), D14g."""
    big = "9" * 100_000 + "x"
    for args in (["--set", f"vehicle.mass={big}"], ["--allocator", big],
                 ["--set", f"allocator.name={big}"], ["--set", f"{big}=1"]):
        rc, out, err = run_cli("simulate", "fl3", *args)
        line = one_line_error(rc, err)
        assert len(line) < 2000


def test_every_zero_means_automatic(run_cli):
    """`--every 0` and `sim.every=0` both mean the automatic recording interval.
    Issue 12 (the reliability round), D14h."""
    rc, out, err = run_cli("simulate", "fl3", "--every", "0", "--duration", "0.5", "--no-progress")
    assert rc == 0, err
    rc2, out2, _ = run_cli("simulate", "fl3", "--set", "sim.every=0", "--duration", "0.5",
                           "--no-progress")
    assert rc2 == 0 and out.splitlines()[1] == out2.splitlines()[1]


def test_the_python_loop_speed_is_not_shown_as_zero(run_cli):
    """The speed of a slow Python-loop run is not printed as 0.00 M steps/s.
    Issue 12 (the reliability round), D14i."""
    rc, out, err = run_cli("simulate", "fl3", "--allocator", "qp-osqp", "--duration", "0.2",
                           "--no-progress")
    assert rc == 0, err
    assert "0.00 M steps/s" not in out and "steps/s" in out


# -- 12: other tracebacks -----------------------------------------------------------------

@pytest.mark.slow
def test_an_empty_source_date_epoch_means_unset(tmp_path):
    """An empty SOURCE_DATE_EPOCH means unset (numpy.f2py, imported on the way, died on
    int('')).

    Issue 12 (the reliability round), D12a."""
    out = tmp_path / "r.pdf"
    p = run("report", "--quick", "--out", str(out), env={**ENV, "SOURCE_DATE_EPOCH": ""},
            timeout=900)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert out.read_bytes()[:5] == b"%PDF-"
    p = run("report", "--out", str(tmp_path / "d"), env={**ENV, "SOURCE_DATE_EPOCH": "x"})
    one_line_error(p.returncode, p.stderr, "SOURCE_DATE_EPOCH")


def test_a_broken_pipe_is_quiet():
    """A reader that closes the pipe early gets no traceback and no BrokenPipeError.
    Issue 12 (the reliability round), D12b."""
    for args in (["scenarios"], ["simulate", "fl3", "--duration", "1", "--csv", "-"]):
        p = subprocess.Popen([sys.executable, "-m", "tiltalloc", *args], env=ENV, cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        p.stdout.readline()
        p.stdout.close()
        err = p.stderr.read().decode()
        p.wait(timeout=120)
        assert "Traceback" not in err and "BrokenPipe" not in err, err


# -- stdout, quiet, progress ----------------------------------------------------------------

def test_dash_means_stdout_and_summary_goes_to_stderr(run_cli):
    rc, out, err = run_cli("simulate", "fl3", "--duration", "1", "--csv", "-")
    assert rc == 0
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0][0] == "t" and len(rows) == 102
    assert "fl3 + pinv" in err
    rc, out, err = run_cli("simulate", "fl3", "--duration", "1", "--json", "-")
    assert json.loads(out)["summary"]["status"] == "ok"


def test_quiet_prints_only_errors(run_cli):
    rc, out, err = run_cli("simulate", "fl3", "--duration", "0.5", "--quiet")
    assert rc == 0 and out == "" and err == ""
    rc, out, err = run_cli("simulate", "fl3", "--duration", "0.5", "--quiet", "--set",
                           "initial.omega=0,0")
    assert rc == 1 and out == "" and "singular" in err


# -- hypothesis: the --set grammar and random TOML documents --------------------------------

hyp = pytest.importorskip("hypothesis")
from tiltalloc.alloc.scenario import SCENARIO_KEYS  # noqa: E402

_KEYS = list(SCENARIO_KEYS) + ["reference.radius", "reference.speed", "reference.kind",
                               "reference.period", "reference.cos_x"]
_number = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.integers(min_value=-10**30, max_value=10**30).map(str),
                    st.sampled_from(["0", "-0", "1e999", "nan", "inf", "-inf", "0x10", "1_0",
                                     "", " ", "true", "1,2", "1,2,3", "3,3,1", ",", "1e-320"]))
_value = st.one_of(_number, st.text(max_size=12),
                   st.lists(_number, min_size=1, max_size=4).map(",".join))
_key = st.one_of(st.sampled_from(_KEYS), st.text(max_size=15),
                 st.sampled_from(_KEYS).map(lambda k: k.upper()),
                 st.sampled_from(_KEYS).map(lambda k: k + "x"))
_assignment = st.one_of(st.tuples(_key, _value).map(lambda kv: f"{kv[0]}={kv[1]}"),
                        st.text(max_size=20))


def _allowed(rc, err):
    assert "Traceback" not in err, err
    if rc == 0:
        return
    assert rc in (1, 2), (rc, err)
    lines = err.strip().splitlines()
    assert lines, "exit without a reason"
    if rc == 2:
        assert len(lines) == 1, err


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(_assignment, min_size=1, max_size=4))
def test_hypothesis_set_grammar(run_cli, assignments):
    args = ["simulate", "fl3", "--no-progress", "--quiet"]
    for a in assignments:
        args += ["--set", a]
    rc, out, err = run_cli(*args, "--duration", "0.03", "--dt", "0.01")
    _allowed(rc, err)


_toml_scalar = st.one_of(st.floats(allow_nan=False), st.integers(-10**6, 10**6),
                         st.booleans(), st.text(max_size=8),
                         st.lists(st.floats(-1e3, 1e3), max_size=4))
_sections = ["vehicle", "reference", "controller", "plant", "limits", "initial", "sim",
             "allocator", "vehicel", "extra"]


@st.composite
def _toml_documents(draw):
    from tiltalloc.alloc.scenario import to_toml

    doc: dict = {}
    if draw(st.booleans()):
        doc["base"] = draw(st.sampled_from(["fl3", "gait", "fl4", "ellipse", "nope", 3]))
    for _ in range(draw(st.integers(0, 4))):
        sec = draw(st.sampled_from(_sections))
        keys = [k.split(".", 1)[1] for k in _KEYS if k.startswith(sec + ".")] or ["x"]
        table = doc.setdefault(sec, {})
        for _ in range(draw(st.integers(0, 3))):
            table[draw(st.one_of(st.sampled_from(keys), st.text(min_size=1, max_size=6)))] = \
                draw(_toml_scalar)
    for k in draw(st.lists(st.sampled_from(["name", "loop", "description", "mas"]),
                           max_size=2)):
        doc[k] = draw(st.one_of(st.sampled_from(["fl3", "gait", "fl4", "x"]), _toml_scalar))
    text = to_toml(doc)
    if draw(st.booleans()):  # damage it
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(st.text(max_size=5)) + text[cut:]
    return text


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(_toml_documents())
def test_hypothesis_random_toml_documents(run_cli, text):
    d = Path(tempfile.mkdtemp(prefix="tiltalloc-hyp-"))
    try:
        f = d / "s.toml"
        f.write_text(text, encoding="utf-8", errors="surrogatepass")
        rc, out, err = run_cli("simulate", str(f), "--no-progress", "--quiet", "--duration",
                               "0.03", "--dt", "0.01")
        _allowed(rc, err)
    finally:
        shutil.rmtree(d, ignore_errors=True)
