"""Time of ``tiltalloc report``, cold and warm, full and quick, with its phases.

    python benchmarks/bench_report.py [--skip-cold] [--quick-only] [--repeats N]

Each measurement is a fresh ``python -m tiltalloc report`` process (the wall time a user
sees, interpreter start included).  *Cold* deletes numba's on-disk cache first, so every
kernel is compiled again; *warm* runs with the cache that run left.  Per run the phases are
printed from the report's own clock:

- imports + kernels: the preload before the workers fork (imports, and numba's kernels
  loaded -- cold: compiled -- once for every worker);
- runs, analyses, figures: time spent inside those tasks, summed over the worker processes
  (more than the wall time when the workers overlap), and when the last one finished;
- typesetting: writing the Typst source and compiling it, in the main process.

Targets (issue 13, on 2 cores): full <= 40 s cold and <= 20 s warm, ``--quick`` <= 8 s warm.
The machine's load average is printed beside each figure: the machine may be shared.
Not run by CI.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, sys
from tiltalloc.reports.report import build_report
info = build_report(sys.argv[1], quick=sys.argv[2] == "1")
t = dict(info.times)
print("TIMES" + json.dumps({"times": t, "sheets": info.n_sheets, "pages": len(info.pages)}))
"""


def clear_numba_cache() -> int:
    n = 0
    for pat in ("*.nbi", "*.nbc"):
        for p in ROOT.rglob(pat):
            p.unlink(missing_ok=True)
            n += 1
    return n


def one(quick: bool, out: Path) -> dict:
    env = dict(os.environ)
    env.pop("SOURCE_DATE_EPOCH", None)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", PROBE, str(out), "1" if quick else "0"],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(p.stderr[-2000:])
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("TIMES"))
    d = json.loads(line[5:])
    d["wall"] = wall
    d["load"] = os.getloadavg()[0]
    return d


def show(label: str, d: dict) -> None:
    t = d["times"]
    print(f"{label:12s} {d['wall']:6.1f} s wall (load {d['load']:.2f}), {d['sheets']} pages | "
          f"imports + kernels {t.get('preload', 0):5.1f} s | "
          f"runs {t.get('busy_run', 0):5.1f} s (last at {t.get('done_run', 0):5.1f}) | "
          f"analyses {t.get('busy_job', 0):5.1f} s (last at {t.get('done_job', 0):5.1f}) | "
          f"figures {t.get('busy_figure', 0):5.1f} s (last at {t.get('done_figure', 0):5.1f}) | "
          f"typesetting {t.get('typeset', 0):4.1f} s | in-process total {t['total']:5.1f} s",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--quick-only", action="store_true")
    ap.add_argument("--repeats", type=int, default=2, help="warm repeats (the best counts)")
    a = ap.parse_args()
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.pdf"
        modes = [True] if a.quick_only else [False, True]
        best = {}
        for quick in modes:
            name = "quick" if quick else "full"
            if not a.skip_cold:
                clear_numba_cache()
                r = one(quick, out)
                show(f"{name} cold", r)
                best[f"{name} cold"] = r["wall"]
            ws = []
            for i in range(max(1, a.repeats)):
                r = one(quick, out)
                show(f"{name} warm{i + 1}", r)
                ws.append(r["wall"])
            best[f"{name} warm"] = min(ws)
    targets = {"full cold": 40.0, "full warm": 20.0, "quick warm": 8.0}
    print("summary: " + ", ".join(
        f"{k} {v:.1f} s" + (f" (target <= {targets[k]:g} s)" if k in targets else "")
        for k, v in best.items()))


if __name__ == "__main__":
    main()
