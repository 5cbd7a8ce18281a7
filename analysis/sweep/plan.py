"""Runs of a sweep: run index -> swept values -> simulation -> one row (in the workers).

The numbering of runs, points and draws is in :mod:`tiltalloc.analysis.sweep`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from functools import lru_cache
from typing import Any

import numpy as np

from tiltalloc.alloc.scenario import Scenario
from tiltalloc.alloc.simulator import simulate
from tiltalloc.alloc.status import Status

from .. import metrics as M
from .spec import _DISTRIBUTIONS, RandomAxis, _apply

__all__ = ["ROW_METRICS", "WALL_CLOCK_METRICS", "run_batch", "warm"]

#: metrics of ``compute_metrics`` that measure wall-clock time: never in a row
WALL_CLOCK_METRICS = ("alloc_median_us", "alloc_worst_us", "steps_per_second")
_NOT_ROW = ("scenario", "allocator", "extra") + WALL_CLOCK_METRICS
#: the metric columns of a row, in order, with their Arrow type names
ROW_METRICS: tuple[tuple[str, str], ...] = tuple(
    (f.name, {"float": "float64", "int": "int64", "bool": "bool", "str": "string"}[
        str(f.type).removesuffix(" | None")])   # None (not applicable) becomes a null
    for f in dataclasses.fields(M.RunMetrics) if f.name not in _NOT_ROW
) + (("ise", "float64"),)


def _columns_of(key: str, value: Any) -> list[tuple[str, Any]]:
    if isinstance(value, (list, tuple)):
        return [(f"{key}[{i}]", float(v)) for i, v in enumerate(value)]
    return [(key, value)]


class _Plan:
    """What a worker needs to turn run indices into rows (built once per worker)."""

    def __init__(self, d: dict[str, Any]):
        self.allocators = d["allocators"]
        self.duration = float(d["duration"])
        self.seed = int(d["seed"])
        self.S = max(1, int(d["samples"]))
        self.grid = [(k, [tuple(v) if isinstance(v, list) else v for v in vals])
                     for k, vals in d["grid"].items()]
        self.shape = tuple(len(v) for _, v in self.grid)
        self.random = []
        for k, r in d["random"].items():
            dist = next(x for x in _DISTRIBUTIONS if x in r)
            params = [tuple(p) if isinstance(p, list) else p for p in r[dist]]
            self.random.append(RandomAxis(k, dist, tuple(params), bool(r["offset"])))
        self.base = Scenario(json.loads(json.dumps(d["base"])))

    def values(self, point: int) -> dict[str, Any]:
        g, k = divmod(point, self.S)
        out: dict[str, Any] = {}
        if self.grid:
            idx = np.unravel_index(g, self.shape)
            for (key, vals), j in zip(self.grid, idx, strict=True):
                v = vals[int(j)]
                out[key] = list(v) if isinstance(v, tuple) else v
        if self.random:
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(k,)))
            for ax in self.random:
                if ax.dist == "choice":
                    v = ax.params[int(rng.integers(len(ax.params)))]
                    out[ax.key] = list(v) if isinstance(v, tuple) else v
                    continue
                a = np.array([p[0] for p in ax.params])
                b = np.array([p[1] for p in ax.params])
                draw = (rng.uniform(a, b) if ax.dist == "uniform" else rng.normal(a, b))
                out[ax.key] = _apply(self.base, ax, [float(x) for x in draw])
        return out

    def row(self, i: int) -> dict[str, Any]:
        point, a = divmod(i, len(self.allocators))
        name = self.allocators[a]
        vals = self.values(point)
        row: dict[str, Any] = {"index": i, "point": point, "allocator": name}
        for k, v in vals.items():
            row.update(_columns_of(k, v))
        try:
            # one validation per run (a scenario's validation checks the path, ~1 ms): the
            # run's values, its length and its allocator in a single set of overrides
            ov = {"sim.duration": self.duration, **vals, "allocator.name": name}
            res = simulate(self.base.with_overrides(ov))
            if res.status == Status.INTERRUPTED:
                # Ctrl-C or SIGTERM in this process (an in-process sweep): the simulator kept
                # the run's rows, but the interrupt is the sweep's -- not a row, and not
                # lost (the sweep went on with the next runs until its end)
                raise KeyboardInterrupt
            m = M.compute_metrics(res)
            ise = M.integral_squared_error(res)
        except Exception as exc:  # noqa: BLE001 - a failing run is a row, not a crash
            m = M.failed_metrics(self.base.name, name, self.duration,
                                 f"{type(exc).__name__}: {exc}")
            ise = math.nan
        for col, _ in ROW_METRICS[:-1]:  # all but ise (not a RunMetrics field)
            row[col] = getattr(m, col)
        row["status"] = str(getattr(m.status, "name", m.status)).lower()
        row["ise"] = ise
        return row


@lru_cache(maxsize=4)
def _plan(spec_json: str) -> _Plan:
    return _Plan(json.loads(spec_json))


def run_batch(spec_json: str, indices: tuple[int, ...]) -> list[dict[str, Any]]:
    """The task: the rows of ``indices`` (run in a worker)."""
    plan = _plan(spec_json)
    return [plan.row(i) for i in indices]


def warm(spec_json: str, duration: float | None = None) -> float:
    """Compile or load every allocator's kernel (one short run each); the seconds taken."""
    t0 = time.perf_counter()
    plan = _plan(spec_json)
    for name in plan.allocators:
        res = simulate(plan.base, name, duration=duration or plan.base.get("sim.dt"))
        if res.status == Status.INTERRUPTED:  # see _Plan.row
            raise KeyboardInterrupt
    return time.perf_counter() - t0



# the names the workers of older drivers import (tasks are pickled by reference)
_run_batch = run_batch
_warm = warm
