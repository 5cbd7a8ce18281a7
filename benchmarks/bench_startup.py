"""Whole-process start-up time of the command line, side by side in one run.

    python benchmarks/bench_startup.py [--runs N] [--baseline DIR] [--imports]

Run by hand, not by CI.  Each command runs as a fresh process of this interpreter with this
checkout first on ``PYTHONPATH`` (``python -m tiltalloc ...``, what the ``tiltalloc`` console
script runs), after one untimed warm-up run each, so numba's cache and the bytecode cache
are warm (``PYTHONDONTWRITEBYTECODE`` is dropped for the child processes).  Printed: the
median wall time over ``N`` runs (the machine is shared: the runs are interleaved, and the
spread is shown as min-max), its ratio to ``python -c pass`` and to the targets of issue 8,
and the median CPU time (user + system) of the process:

- ``tiltalloc scenarios`` <= 0.7 s;
- ``tiltalloc simulate fl3 --duration 10`` <= 1.5 s.

``--baseline DIR`` times the same commands from another checkout (e.g. an older commit,
``git worktree add`` or ``git archive``) in the same interleaved runs, and prints the ratio.
``--imports`` adds, per command, the heavy libraries the process imported and the slowest
imports by cumulative time (from ``python -X importtime``), to see where the time goes.
"""

from __future__ import annotations

import argparse
import os
import resource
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


def _env(root: Path) -> dict[str, str]:
    env = dict(os.environ)
    # an installed package has its bytecode compiled; without this (when the caller sets
    # PYTHONDONTWRITEBYTECODE) every run would compile the checkout's sources again
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
    return env


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(root: Path, args: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one fresh process."""
    c0, t0 = _cpu(), time.perf_counter()
    subprocess.run([sys.executable, *args], env=_env(root), cwd=root, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0, _cpu() - c0


def _imports(root: Path, args: list[str], top: int) -> tuple[list[str], list[tuple[float, str]]]:
    """The heavy top-level packages imported, and the ``top`` slowest imports (cumulative)."""
    p = subprocess.run([sys.executable, "-X", "importtime", *args], env=_env(root), cwd=root,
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
    ap.add_argument("--baseline", type=Path, metavar="DIR",
                    help="another checkout to time beside this one")
    ap.add_argument("--imports", action="store_true", help="show what each command imports")
    ap.add_argument("--top", type=int, default=12, help="slowest imports shown per command")
    args = ap.parse_args()

    roots = {"this": ROOT}
    if args.baseline is not None:
        if not (args.baseline / "tiltalloc" / "__init__.py").is_file():
            ap.error(f"--baseline {args.baseline}: not a tiltalloc checkout")
        roots["baseline"] = args.baseline.resolve()
    jobs = [(tag, root, label, cmd) for tag, root in roots.items()
            for label, cmd, _ in COMMANDS if tag == "this" or cmd[0] != "-c"]
    for _, root, _, cmd in jobs:  # warm numba's cache, the bytecode and the OS file cache
        _run(root, cmd)
    times: dict[tuple[str, str], list[float]] = {(tag, label): [] for tag, _, label, _ in jobs}
    cpu: dict[tuple[str, str], list[float]] = {(tag, label): [] for tag, _, label, _ in jobs}
    for _ in range(args.runs):  # interleaved, so that a busy moment hits every command
        for tag, root, label, cmd in jobs:
            wall, used = _run(root, cmd)
            times[tag, label].append(wall)
            cpu[tag, label].append(used)

    base = statistics.median(times["this", COMMANDS[0][0]])
    print(f"whole-process wall time, median of {args.runs} interleaved runs (warm caches), "
          f"{sys.executable}")
    if "baseline" in roots:
        print(f"this checkout: {ROOT}\nbaseline:      {roots['baseline']}")
    head = f"{'command':32s} {'median':>8s} {'min-max':>13s} {'x pass':>7s} {'target':>7s}" \
           f" {'x target':>8s} {'cpu':>8s}"
    print(head + (f" {'baseline':>8s} {'x base':>7s} {'cpu':>8s}" if "baseline" in roots
                  else ""))
    for label, _, target in COMMANDS:
        ts = times["this", label]
        med = statistics.median(ts)
        tgt = f"{target:.2f} s" if target else ""
        rel = f"{med / target:8.2f}" if target else " " * 8
        line = (f"{label:32s} {med:6.3f} s {min(ts):5.3f}-{max(ts):5.3f} s {med / base:7.1f}"
                f" {tgt:>7s} {rel} {statistics.median(cpu['this', label]):6.3f} s")
        if ("baseline", label) in times:
            old = statistics.median(times["baseline", label])
            line += (f" {old:6.3f} s {med / old:7.2f}"
                     f" {statistics.median(cpu['baseline', label]):6.3f} s")
        print(line)
    print("(cpu: median user + system time of the process, less sensitive than wall time to "
          "a busy machine)")

    if args.imports:
        for label, cmd, _ in COMMANDS[1:]:
            heavy, slow = _imports(ROOT, cmd, args.top)
            print(f"\n{label}: heavy libraries imported: {', '.join(heavy) or 'none'}")
            for cum, name in slow:
                print(f"  {cum:6.3f} s  {name}")


if __name__ == "__main__":
    main()
