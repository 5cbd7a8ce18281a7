"""Seconds from SIGINT / SIGTERM to exit of ``compare``, ``sweep`` and ``report``, busy.

    python benchmarks/bench_signal_exit.py [--load] [--repo DIR] [--commands compare,sweep]

Run by hand, not by CI (about 2 minutes).  Each command starts in its own process group
with SIGINT and SIGTERM at their default action, is signalled once its workers exist and
it has run a few seconds, and is timed until it exits; then its process group is polled
until it is empty (no worker left).  ``--load`` runs a ``nice -n 19`` busy loop beside it.
``--repo`` runs another checkout's code with this interpreter's packages (PYTHONPATH).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """scenario = "fl3"
allocators = ["pinv", "nullspace"]
duration = 400.0
[grid]
"vehicle.mass" = { start = 0.9, stop = 1.1, num = 40 }
"""


def _default_signals() -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, IndexError):
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
    return out


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except OSError:
        return None


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def measure(args: list[str], sig: int, after: float, repo: Path, tmp: Path
            ) -> tuple[int, float, float, bool]:
    """(exit status, seconds to exit, seconds until the group is empty, traceback seen)."""
    env = {**os.environ, "PYTHONPATH": str(repo)}
    env.pop("SOURCE_DATE_EPOCH", None)
    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", *args], cwd=tmp, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         preexec_fn=_default_signals, start_new_session=True)
    t0 = time.monotonic()
    while p.poll() is None and not (_children(p.pid) and time.monotonic() - t0 > after):
        time.sleep(0.1)
    if p.poll() is not None:
        raise RuntimeError(f"{args[0]} ended before the signal: {p.stderr.read().decode()}")
    t_sig = time.monotonic()
    os.kill(p.pid, sig)
    err = p.communicate(timeout=120)[1].decode()
    t_exit = time.monotonic() - t_sig
    if os.environ.get("BENCH_DEBUG"):
        left = [f"{d.name}: {(d / 'stat').read_text().rsplit(')', 1)[1].split()[:2]}"
                for d in Path("/proc").iterdir()
                if d.name.isdigit() and _pgid(int(d.name)) == p.pid]
        print(f"signal at {t_sig:.3f}, exit seen at {t_sig + t_exit:.3f}; left at exit:",
              left, "\nstderr:", err[-3000:], file=sys.stderr)
    while _group_alive(p.pid) and time.monotonic() - t_sig < 60:
        time.sleep(0.02)
    t_gone = time.monotonic() - t_sig
    if _group_alive(p.pid):
        os.killpg(p.pid, signal.SIGKILL)
    return p.returncode, t_exit, t_gone, "Traceback" in err or "never retrieved" in err


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--load", action="store_true")
    ap.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--commands", default="compare,sweep,report")
    a = ap.parse_args()
    busy = (subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", "while True: pass"])
            if a.load else None)
    try:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            (tmp / "s.toml").write_text(SPEC)
            cmds = {
                "compare": (["compare", "fl3", "--allocators", "pinv,qp,nullspace",
                             "--duration", "200000", "--json", "t.json", "--no-progress"], 6.0),
                "sweep": (["sweep", "s.toml", "--out", "o", "--scheduler", "local",
                           "--workers", "2", "--no-progress"], 6.0),
                "report": (["report", "--quick", "--out", "r.pdf", "--no-progress"], 3.0),
            }
            print(f"repo {a.repo}, load {'busy loop' if a.load else 'none'}, "
                  f"loadavg {os.getloadavg()[0]:.1f}")
            print(f"{'command':8} {'signal':8} {'exit':>5} {'to exit [s]':>12} "
                  f"{'group gone [s]':>15} traceback")
            for name in a.commands.split(","):
                args, after = cmds[name]
                for sig in (signal.SIGINT, signal.SIGTERM):
                    import shutil

                    for f in ("t.json", "o", "r.pdf"):
                        shutil.rmtree(tmp / f, ignore_errors=True)
                        with contextlib.suppress(OSError):
                            (tmp / f).unlink()
                    rc, t_exit, t_gone, tb = measure(args, sig, after, a.repo, tmp)
                    print(f"{name:8} {signal.Signals(sig).name:8} {rc:>5} {t_exit:>12.2f} "
                          f"{t_gone:>15.2f} {'yes' if tb else 'no'}", flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()


if __name__ == "__main__":
    main()
