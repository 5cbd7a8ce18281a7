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
}


def _default_signals() -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)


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
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_a_signal_ends_the_command_within_2_s_leaving_nothing(tmp_path, busy_loop, cmd, sig):
    (tmp_path / "s.toml").write_text(SPEC)
    args, busy = COMMANDS[cmd]
    env = {k: v for k, v in os.environ.items() if k != "SOURCE_DATE_EPOCH"}
    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", *args], cwd=tmp_path, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_default_signals, start_new_session=True)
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
        t0 = time.monotonic()
        if sig == signal.SIGINT:
            os.killpg(p.pid, sig)  # a terminal's Ctrl-C: the workers get it too
        else:
            os.kill(p.pid, sig)
        err = p.communicate(timeout=60)[1]
        exited = time.monotonic() - t0
        while _group_alive(p.pid) and time.monotonic() - t0 < BUDGET:
            time.sleep(0.01)
        gone = not _group_alive(p.pid)
    finally:
        if p.poll() is None or _group_alive(p.pid):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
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
