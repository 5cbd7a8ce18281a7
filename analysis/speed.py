"""The allocators' speed in the compiled loop, measured side by side (the report's speed page).

Ratios, not absolute numbers, are what compare: every repeat runs each allocator in turn, so
a change of machine load hits them alike.  The full benchmarks are ``benchmarks/``.
"""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Sequence
from typing import Any

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.allocators import available_allocators

from . import metrics as M

__all__ = ["measure_speed"]


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def measure_speed(duration: float = 100.0, repeats: int = 3,
                  allocators: Sequence[str] = ("pinv", "wpinv", "nullspace", "gait", "qp"),
                  scenario: str = "fl3", timing_samples: int = 50) -> dict[str, Any]:
    """Steps per second of each allocator in the compiled loop, measured side by side.

    Each repeat runs every allocator once, in turn, so a change of machine load hits them
    alike; the fastest repeat counts.  Ratios are to ``pinv``.  Also the Python
    ``allocate()`` time per call (:func:`tiltalloc.analysis.metrics.time_allocation`).
    """
    load0 = os.getloadavg()
    have = set(available_allocators(load_scenario(scenario).loop.name))
    names = [n for n in allocators if n in have]
    best = {n: math.inf for n in names}
    steps = {}
    last = {}
    for n in names:  # warm-up: load the compiled kernels outside the timing
        simulate(scenario, n, duration=1.0)
    for _ in range(repeats):
        for n in names:
            res = simulate(scenario, n, duration=duration, every=100)
            best[n] = min(best[n], res.wall_time)
            steps[n] = res.steps_done
            last[n] = res
    rows = []
    ref = steps.get("pinv", 0) / best["pinv"] if "pinv" in best else math.nan
    for n in names:
        sps = steps[n] / best[n]
        res = simulate(scenario, n, duration=10.0)
        med, worst = M.time_allocation(res, n_samples=timing_samples)
        rows.append({"name": n, "steps_per_second": sps, "ratio": sps / ref,
                     "alloc_median_us": med * 1e6, "alloc_worst_us": worst * 1e6})
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cores = os.cpu_count() or 1
    return {"scenario": scenario, "duration": duration, "repeats": repeats, "rows": rows,
            "cpu": _cpu_name(), "cores": cores, "python": platform.python_version(),
            "load_before": load0, "load_after": os.getloadavg()}
