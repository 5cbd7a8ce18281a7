"""The 19-angle ellipse sweep of the null-space drift (issue 24, item 2: under 30 s).

    python benchmarks/bench_null_drift.py [--runs N] [--scheduler inprocess|local]

Run by hand, not by CI.  After one untimed angle (numba's cache loaded, the kernels
dispatched), each run times, interleaved on this shared machine:

- ``ellipse_angle_sweep()``: 19 angles 0..90 deg of ``tiltrotor-ellipse`` + ``pinv``, each
  the slow flow at the orbit its start reaches and the slope of 30 simulated periods;
- one angle alone (``angle_point``), the unit the sweep is made of.

Printed: the median wall time over ``N`` runs (min-max) and the sweep over 19 angles alone.
"""

from __future__ import annotations

import argparse
import statistics
import time


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scheduler", default="inprocess")
    a = ap.parse_args()
    from tiltalloc.alloc.scenario import resolve_scenario
    from tiltalloc.analysis.null_drift_sweep import angle_point, ellipse_angle_sweep

    sc = resolve_scenario("tiltrotor-ellipse", "pinv")
    angle_point(0, sc, "pinv", 0.0)  # untimed: the caches
    sweep, one = [], []
    for _ in range(a.runs):
        sweep.append(_time(lambda: ellipse_angle_sweep(scheduler=a.scheduler)))
        one.append(_time(lambda: angle_point(0, sc, "pinv", 15.0)))
    for name, v in (("19-angle sweep", sweep), ("one angle", one)):
        print(f"{name:16s} median {statistics.median(v):7.2f} s  ({min(v):.2f}-{max(v):.2f}, "
              f"{a.runs} runs)")
    ratio = statistics.median(sweep) / (19 * statistics.median(one))
    print(f"sweep / (19 x one angle) = {ratio:.3f}")


if __name__ == "__main__":
    main()
