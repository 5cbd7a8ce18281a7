"""An interrupted command ends within 2 s, exits 130 or 143, leaves no process and prints
no traceback, even under load (issue 19, item 2).

Each command starts in its own process group with SIGINT and SIGTERM at their default
action (so that this holds when the suite itself runs with SIGINT ignored: ``nohup``, ``cmd
&``), beside a ``nice -n 19`` busy loop.  Once it is busy -- its workers exist, or it has
used a few seconds of CPU -- it gets SIGINT on its whole process group (what a terminal's
Ctrl-C does: the workers get it too) or SIGTERM on itself (what ``kill`` does).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _procs import default_signals

pytestmark = [pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                 reason="reads a process's CPU time and children in /proc"),
              # one at a time on one xdist worker (with test_reliability's signal tests):
              # two measured commands beside each other would each be the other's load
              pytest.mark.xdist_group("signals")]

#: the budget from the signal to the command's exit and its process group's end [s]
BUDGET = 2.0

SPEC = """scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 400.0
[grid]
"vehicle.mass" = { start = 0.9, stop = 1.1, num = 40 }
"""

# (arguments, what "busy" means: "workers" = a child process exists, or CPU seconds used)
COMMANDS = {
    "simulate": (["simulate", "fl3", "--duration", "1000000", "--csv", "out.csv",
                  "--no-progress"], 3.0),
    "compare": (["compare", "fl3", "--allocators", "pinv,qp,nullspace", "--duration",
                 "200000", "--json", "out.json", "--no-progress"], "workers"),
    "sweep": (["sweep", "s.toml", "--out", "rows", "--scheduler", "local", "--workers", "2",
               "--no-progress"], "workers"),
    "analyze": (["analyze", "fl3", "--json", "out.json", "--quiet", "--no-gain-scan"], 3.0),
    "report": (["report", "--quick", "--out", "out.pdf", "--no-progress"], "workers"),
    # busy in its orbit analyses: the engine's forked workers, each on its CPU budget
    "advise": (["advise", "ellipse", "--allocators", "pinv,nullspace", "--starts", "1",
                "--duration", "5", "--stability-budget", "600", "--no-progress"], "workers"),
}


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _has_child(pid: int) -> bool:
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, IndexError):
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    return True
    return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def busy_loop():
    """A lowest-priority busy loop beside the command: the load of the measurement."""
    p = subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", "while True: pass"])
    yield
    p.kill()
    p.wait()


def _leftovers(d: Path) -> list[str]:
    """Temporary files a writer left (every writer writes a hidden temporary, then renames)."""
    return [str(p.relative_to(d)) for p in d.rglob(".*")]


@pytest.mark.slow
def _signal_and_wait(p, sig: int, group: bool) -> tuple[str, float, bool]:
    """Send ``sig`` (to the process group: a terminal's Ctrl-C or ``kill -TERM -PGID``; else
    ``kill -TERM PID``), wait for the exit: (stderr, seconds to exit, group gone within
    ``BUDGET`` s)."""
    t0 = time.monotonic()
    if group:
        os.killpg(p.pid, sig)
    else:
        os.kill(p.pid, sig)
    err = p.communicate(timeout=60)[1]
    exited = time.monotonic() - t0
    while _group_alive(p.pid) and time.monotonic() - t0 < BUDGET:
        time.sleep(0.01)
    return err, exited, not _group_alive(p.pid)


def _reap(p) -> None:
    """Whatever the test did: nothing of the command's group is left running."""
    if p.poll() is None or _group_alive(p.pid):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_a_signal_ends_the_command_within_2_s_leaving_nothing(tmp_path, busy_loop, cmd, sig):
    (tmp_path / "s.toml").write_text(SPEC)
    args, busy = COMMANDS[cmd]
    env = {k: v for k, v in os.environ.items() if k != "SOURCE_DATE_EPOCH"}
    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", *args], cwd=tmp_path, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         preexec_fn=default_signals, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while p.poll() is None and time.monotonic() < deadline:
            if busy == "workers":
                if _has_child(p.pid) and _cpu_seconds(p.pid) > 1.0:
                    break
            elif _cpu_seconds(p.pid) > busy:
                break
            time.sleep(0.1)
        assert p.poll() is None, f"{cmd} ended before it was signalled: {p.communicate()}"
        # SIGINT as a terminal's Ctrl-C: to the group, the workers get it too
        err, exited, gone = _signal_and_wait(p, sig, group=sig == signal.SIGINT)
    finally:
        _reap(p)
    assert p.returncode == 128 + sig, err
    assert exited <= BUDGET, f"{cmd} took {exited:.2f} s to exit after {sig!r}"
    assert gone, f"{cmd} left processes in its group {BUDGET} s after {sig!r}"
    assert "Traceback" not in err and "never retrieved" not in err, err
    assert err.strip().splitlines() == ["tiltalloc: interrupted"], err
    # outputs complete or absent
    assert _leftovers(tmp_path) == []
    for name in ("out.json",):
        if (tmp_path / name).exists():
            json.loads((tmp_path / name).read_text())
    if (tmp_path / "out.pdf").exists():
        data = (tmp_path / "out.pdf").read_bytes()
        assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")


# -- at each phase of a command (issue 25, D12 and D13) ----------------------------------

#: runs ``tiltalloc ARGS`` with one pause, at the phase named by argv[1]: the marker file
#: argv[2] appears when the command is there, and it waits there (in Python: a signal's
#: handler runs at once) until it is signalled.  The phases are reached through the
#: functions the command calls, so each signal lands where its name says.
PHASE_HOOK = r'''
import os, sys, time

if __name__ == "__main__":  # a spawned worker imports this file as __mp_main__
    phase, marker, command = sys.argv[1], sys.argv[2], sys.argv[3]

    def pause():
        with open(marker, "w") as fh:
            fh.write(phase)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120.0:
            time.sleep(0.01)

    def before(owner, name):  # the first call only (an abort may call it again)
        orig, first = getattr(owner, name), [True]
        def hooked(*a, **k):
            if first.pop() if first else False:
                pause()
            return orig(*a, **k)
        setattr(owner, name, hooked)

    if phase == "estimate":  # the kernels compiled and one run timed, in this process
        from tiltalloc.analysis.sweep import runner
        before(runner, "_estimate_run")
    elif phase == "cluster-start":  # the LocalCluster starting (in the engine's start thread)
        import distributed
        before(distributed, "LocalCluster")
    elif phase == "workers-up":  # the cluster's workers up, its client not yet
        import distributed
        before(distributed, "Client")
    elif phase == "runs":  # a result back, the other workers busy
        from tiltalloc.analysis.sweep import store
        before(store, "write_part")
    elif phase == "parquet-write":  # a part file half written: its temporary on disk
        import pyarrow.parquet as pq
        orig_write = pq.write_table
        def write_table(table, where, *a, **k):
            orig_write(table, where, *a, **k)
            pause()
        pq.write_table = write_table
    elif phase == "shutdown":  # every run done, the client closing the cluster
        import distributed
        before(distributed.Client, "close")
    elif phase == "summary":  # the workers ended, the summary being printed
        from tiltalloc.analysis.sweep import result
        before(result.Sweep, "summary")
    elif phase == "a-run":  # a simulation under way in this process, between two chunks
        from tiltalloc.alloc.simulator import driver
        orig_advance = driver.advance_in_chunks
        def real_run():  # a sweep's: once a part is written (not a warm-up or probe run)
            if command != "sweep":
                return True
            return os.path.isdir("rows") and any(n.startswith("part-")
                                                 for n in os.listdir("rows"))
        def advance_in_chunks(advance, *a, **k):
            if not real_run():
                return orig_advance(advance, *a, **k)
            def paused(*aa, **kk):
                pause()
                return advance(*aa, **kk)
            return orig_advance(paused, *a, **k)
        driver.advance_in_chunks = advance_in_chunks
    elif phase == "output":  # compare's JSON being written
        from tiltalloc.analysis import compare
        before(compare, "write_text")
    sys.argv = ["tiltalloc"] + sys.argv[3:]
    from tiltalloc.cli import run
    run()
'''

SHORT_SPEC = """scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 20.0
[grid]
"vehicle.mass" = { start = 0.9, stop = 1.1, num = 8 }
"""

_SWEEP_LOCAL = ["sweep", "short.toml", "--out", "rows", "--scheduler", "local", "--workers",
                "2", "--batch-size", "2", "--no-progress"]
_SWEEP_HERE = ["sweep", "short.toml", "--out", "rows", "--scheduler", "inprocess",
               "--batch-size", "2", "--no-progress"]
# 3 x 1.2e6 steps: estimated above the in-process threshold (a cluster), about 1 s of work
_COMPARE = ["compare", "fl3", "--allocators", "pinv,qp,nullspace", "--duration", "12000",
            "--json", "out.json", "--no-progress"]

# a few seconds of runs estimated: in this process
_COMPARE_HERE = ["compare", "fl3", "--allocators", "pinv,nullspace", "--duration", "10",
                 "--json", "out.json", "--no-progress"]

PHASES = [(_SWEEP_LOCAL, p) for p in ("estimate", "cluster-start", "workers-up", "runs",
                                      "parquet-write", "shutdown", "summary")]
PHASES += [(_SWEEP_HERE, p) for p in ("estimate", "a-run", "runs", "parquet-write",
                                      "summary")]
PHASES += [(_COMPARE, p) for p in ("cluster-start", "workers-up", "shutdown", "output")]
PHASES += [(_COMPARE_HERE, "a-run")]


def _phase_id(args: list[str], phase: str) -> str:
    where = args[5] if args[0] == "sweep" else "here" if args is _COMPARE_HERE else "local"
    return f"{args[0]}-{where}-{phase}"


def _signal_at_phase(tmp_path: Path, args: list[str], phase: str, sig: int, group: bool):
    (tmp_path / "short.toml").write_text(SHORT_SPEC)
    hook = tmp_path / "hook.py"
    hook.write_text(PHASE_HOOK)
    marker = tmp_path / "at-phase"
    env = {k: v for k, v in os.environ.items() if k != "SOURCE_DATE_EPOCH"}
    p = subprocess.Popen([sys.executable, str(hook), phase, str(marker), *args], cwd=tmp_path,
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         preexec_fn=default_signals, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while p.poll() is None and not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.poll() is None and marker.exists(), \
            f"never reached {phase}: {p.poll()}, {p.stderr.read() if p.poll() is not None else ''}"
        time.sleep(0.2)
        err, _, gone = _signal_and_wait(p, sig, group)
    finally:
        _reap(p)
    return p.returncode, err, gone


# every phase once, the three ways a signal comes taken in turn (each phase under all three
# was 48 processes, a few CPU-minutes of the suite, for the same code paths)
_SIGNALS = [(signal.SIGTERM, False, "SIGTERM-pid"), (signal.SIGTERM, True, "SIGTERM-group"),
            (signal.SIGINT, True, "SIGINT-group")]
_PHASE_CASES = [(a, p, *_SIGNALS[k % 3][:2]) for k, (a, p) in enumerate(PHASES)]
_PHASE_IDS = [f"{_phase_id(a, p)}-{_SIGNALS[k % 3][2]}" for k, (a, p) in enumerate(PHASES)]


@pytest.mark.slow
@pytest.mark.parametrize("args, phase, sig, group", _PHASE_CASES, ids=_PHASE_IDS)
def test_a_signal_at_each_phase_exits_128_plus_it_with_one_line_and_nothing_left(
        tmp_path, args, phase, sig, group):
    """SIGTERM exits 143 and SIGINT 130 whatever the command was doing -- the kernels'
    warm-up, the cluster's start, the runs, a Parquet part half written, the cluster's
    close, the summary -- with the one line ``tiltalloc: interrupted`` (no worker's
    traceback, no "Task exception was never retrieved"), no process and no temporary left."""
    rc, err, gone = _signal_at_phase(tmp_path, args, phase, sig, group)
    assert rc == 128 + sig, err
    assert "Traceback" not in err and "never retrieved" not in err, err
    assert err.strip().splitlines()[-1:] == ["tiltalloc: interrupted"], err
    assert gone, f"processes left in the group {BUDGET} s after {sig!r} at {phase}"
    assert _leftovers(tmp_path) == []
    if (tmp_path / "rows").exists():  # every part file written is whole
        import pyarrow.parquet as pq

        rows = pq.read_table(tmp_path / "rows").to_pylist()
        # a run cut short by the interrupt is not a row (it was, with status "interrupted",
        # and the in-process sweep went on to its end as if nothing had come)
        assert "interrupted" not in {r["status"] for r in rows}
        if phase == "a-run":
            assert len(rows) < 16
    if phase == "a-run" and args[0] == "compare":  # interrupted before its output
        assert not (tmp_path / "out.json").exists()
