"""Whole-process start-up time of the command line, side by side in one run.

    python benchmarks/bench_startup.py [--runs N] [--imports]

Run by hand, not by CI.  Each command runs as a fresh process of this interpreter with this
checkout first on ``PYTHONPATH`` (``python -m tiltalloc ...``, what the ``tiltalloc`` console
script runs), after one untimed warm-up run each, so numba's cache and the bytecode cache
are warm (``PYTHONDONTWRITEBYTECODE`` is dropped for the child processes).  Printed: the
median wall time over ``N`` runs (the machine is shared; the spread is shown as min-max),
and its ratio to ``python -c pass`` and to the targets of issue 8:

- ``tiltalloc scenarios`` <= 0.7 s;
- ``tiltalloc simulate fl3 --duration 10`` <= 1.5 s.

``--imports`` adds, per command, the heavy libraries the process imported and the slowest
imports by cumulative time (from ``python -X importtime``), to see where the time goes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMANDS: list[tuple[str, list[str], float | None]] = [
    ("python -c pass", ["-c", "pass"], None),
    ("tiltalloc scenarios", ["-m", "tiltalloc", "scenarios"], 0.7),
    ("tiltalloc simulate fl3 (10 s)",
     ["-m", "tiltalloc", "simulate", "fl3", "--duration", "10", "--no-progress"], 1.5),
]

HEAVY = ("numba", "scipy", "control", "matplotlib", "cvxpy", "osqp", "qpsolvers", "pandas",
         "tqdm")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # an installed package has its bytecode compiled; without this (when the caller sets
    # PYTHONDONTWRITEBYTECODE) every run would compile this checkout's sources again
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def _run(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], env=_env(), cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _imports(args: list[str], top: int) -> tuple[list[str], list[tuple[float, str]]]:
    """The heavy top-level packages imported, and the ``top`` slowest imports (cumulative)."""
    p = subprocess.run([sys.executable, "-X", "importtime", *args], env=_env(), cwd=ROOT,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rows = []
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cum, name = (x.strip() for x in line[len("import time:"):].split("|"))
        rows.append((int(cum) / 1e6, name))
    heavy = sorted({n.split(".")[0] for _, n in rows} & set(HEAVY))
    return heavy, sorted(rows, reverse=True)[:top]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="timed runs per command (median)")
    ap.add_argument("--imports", action="store_true", help="show what each command imports")
    ap.add_argument("--top", type=int, default=12, help="slowest imports shown per command")
    args = ap.parse_args()

    for _, cmd, _ in COMMANDS:  # warm numba's cache and the OS file cache
        _run(cmd)
    times: dict[str, list[float]] = {label: [] for label, _, _ in COMMANDS}
    for _ in range(args.runs):  # interleaved, so that a busy moment hits every command
        for label, cmd, _ in COMMANDS:
            times[label].append(_run(cmd))

    base = statistics.median(times[COMMANDS[0][0]])
    print(f"whole-process wall time, median of {args.runs} runs (warm cache), {sys.executable}")
    print(f"{'command':32s} {'median':>8s} {'min-max':>13s} {'x pass':>7s} {'target':>7s}"
          f" {'x target':>8s}")
    for label, _, target in COMMANDS:
        ts = times[label]
        med = statistics.median(ts)
        tgt = f"{target:.2f} s" if target else ""
        rel = f"{med / target:8.2f}" if target else ""
        print(f"{label:32s} {med:6.3f} s {min(ts):5.3f}-{max(ts):5.3f} s {med / base:7.1f}"
              f" {tgt:>7s} {rel}")

    if args.imports:
        for label, cmd, _ in COMMANDS[1:]:
            heavy, slow = _imports(cmd, args.top)
            print(f"\n{label}: heavy libraries imported: {', '.join(heavy) or 'none'}")
            for cum, name in slow:
                print(f"  {cum:6.3f} s  {name}")


if __name__ == "__main__":
    main()
