"""Parameter sweeps and Monte Carlo runs on Dask: ``tiltalloc sweep SPEC.toml``.

A *spec* names a base scenario, the allocators and axes over any ``--set`` key::

    scenario = "fl3"                  # built-in name or a path
    allocators = ["pinv", "nullspace"]
    duration = 100.0                  # optional, else the scenario's
    seed = 1
    samples = 0                       # random draws per grid point (0: grid only)
    [set]                             # fixed overrides, as --set
    "limits.omega_min" = 0.0
    [grid]
    "vehicle.mass" = [0.9, 1.0, 1.1]
    "controller.hold_gain" = { start = 0.5, stop = 2.0, num = 4 }
    [random]
    "initial.position" = { normal = [0.0, 1.0], offset = true }
    "plant.saturation" = { choice = ["clip", "clamp"] }

Runs = allocators x grid points x max(1, samples).  Run ``i`` is point ``p = i //
n_allocators`` with allocator ``i % n_allocators``; point ``p`` is grid point ``p //
S`` and draw ``k = p % S`` (``S = max(1, samples)``, grid axes in spec order, the last one
fastest).  Draw ``k`` comes from ``numpy.random.SeedSequence(seed, spawn_key=(k,))`` (the
k-th child of ``SeedSequence(seed).spawn``), axes drawn in spec order: it depends on the
seed and ``k`` only -- never on the workers or the batching -- and is the same at every
grid point and for every allocator (common random numbers: a difference between two
allocators or two grid points is not sampling noise).

Each run is reduced to one row: ``index``, ``point``, ``allocator``, every swept value (a
list-valued key as one column per component, ``initial.position[0]`` ...), every
deterministic metric of :func:`analysis.metrics.compute_metrics` under its JSON name, the
integral of the squared error ``ise``, and ``verdict``, ``reason``, ``status``, ``error``.
Wall-clock numbers (allocation time, steps/s) are not in the rows and their timing is not
done.  A run that raises, or whose drawn value is out of the key's range, is a row with
verdict ``failed`` and the reason.

Rows go to a Parquet dataset under ``--out``: one file ``part-<first>-<last>.parquet`` per
completed batch (written to a hidden temporary name, then renamed, so a file is whole or
absent), beside ``_spec.toml`` (the spec as given), ``_sweep.json`` (the expanded spec,
run count and columns) and ``_versions.json``; ``pyarrow.parquet.read_table(DIR)`` reads
them all (files starting with ``_`` or ``.`` are not data).  ``resume=True`` reads the
``index`` column of the files present and runs only the missing indices, so no row is
written twice.  The driver holds only the batches in flight: memory is flat in the number
of runs.

Engine (:func:`execute`, shared with ``compare``): Dask distributed.  Default an embedded
``LocalCluster`` with one single-threaded worker process per core (``workers``); or an
existing cluster at ``scheduler="tcp://HOST:PORT"``.  Work whose estimated compute time is
below :data:`IN_PROCESS_SECONDS` runs in this process instead, because starting a cluster
and loading the kernels in each worker costs about that much (``scheduler="inprocess"`` or
``"local"`` forces the choice).  Runs are batched into tasks of about
:data:`BATCH_SECONDS` (the scheduler costs about 1 ms per task).  The numba kernels are
compiled (or loaded) once in this process before any worker starts, because concurrent
cache writes crash (numba #4807); on an external cluster one warm-up task runs on one
worker before the others get work.  A worker that dies has its batches re-run by the
scheduler (up to ``distributed.scheduler.allowed-failures`` times); Ctrl-C or SIGTERM
cancels what is in flight, closes the cluster and keeps every file written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import logging
import math
import os
import platform
import sys
import time
import tomllib
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as M

__all__ = ["SweepSpec", "GridAxis", "RandomAxis", "Sweep", "load_spec", "sweep", "execute",
           "run_cli", "ROW_METRICS", "WALL_CLOCK_METRICS", "IN_PROCESS_SECONDS",
           "BATCH_SECONDS", "LOCAL_CLUSTER_CONFIG", "CONNECT_TIMEOUT", "SPEC_KEYS",
           "default_workers"]

#: estimated compute time [s] under which work runs in this process: starting a LocalCluster
#: of two workers and loading the kernels in each took about 5 s on a 2-core machine
IN_PROCESS_SECONDS = 5.0
#: target compute time [s] of one task (batch of runs)
BATCH_SECONDS = 0.5

#: Dask settings of the embedded LocalCluster.  No dashboard, so no use for the workers'
#: statistical profiler (a thread that samples the task's stack every 10 ms).  The nanny's
#: default ``MALLOC_TRIM_THRESHOLD_=65536`` is unset: setting it switches off glibc's
#: dynamic mmap threshold, so every state history (> 128 KiB) is mmapped and unmapped again,
#: page faults included -- measured at +13 % CPU per run (benchmarks/bench_sweep.py).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}
#: time [s] allowed to reach an external scheduler
CONNECT_TIMEOUT = 10.0
#: the spec's top-level keys
SPEC_KEYS = ("scenario", "allocators", "duration", "seed", "samples", "set", "grid", "random")
#: metrics of ``compute_metrics`` that measure wall-clock time: never in a row
WALL_CLOCK_METRICS = ("alloc_median_us", "alloc_worst_us", "steps_per_second")
_NOT_ROW = ("scenario", "allocator", "extra") + WALL_CLOCK_METRICS
#: the metric columns of a row, in order, with their Arrow type names
ROW_METRICS: tuple[tuple[str, str], ...] = tuple(
    (f.name, {"float": "float64", "int": "int64", "bool": "bool", "str": "string"}[
        str(f.type).removesuffix(" | None")])   # None (not applicable) becomes a null
    for f in dataclasses.fields(M.RunMetrics) if f.name not in _NOT_ROW
) + (("ise", "float64"),)
_DISTRIBUTIONS = ("uniform", "normal", "choice")
_QUANTILE_METRICS = ("final_error", "rms_error", "ise", "final_split", "min_omega",
                     "time_at_limit")


def default_workers(n_tasks: int | None = None) -> int:
    """Worker processes: one per core (at most one per task when ``n_tasks`` is given)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores if n_tasks is None else min(cores, n_tasks))


# --- the spec -----------------------------------------------------------------------------

def _err(msg: str):
    from tiltalloc.alloc.errors import ConfigError

    return ConfigError(msg)


@dataclass(frozen=True)
class GridAxis:
    """A grid axis: ``key`` takes each of ``values`` (already parsed)."""

    key: str
    values: tuple


@dataclass(frozen=True)
class RandomAxis:
    """A random axis: ``dist`` in uniform/normal/choice with ``params``; ``offset`` adds the
    draw to the scenario's value instead of replacing it.  For uniform/normal ``params`` is
    one (a, b) pair per component (scalar keys: one pair)."""

    key: str
    dist: str
    params: tuple
    offset: bool = False


@dataclass
class SweepSpec:
    """A validated sweep spec (see the module docstring for the format)."""

    scenario: Any                    # name or path as given
    allocators: tuple[str, ...]
    duration: float
    seed: int
    samples: int
    sets: dict[str, Any]
    grid: tuple[GridAxis, ...]
    random: tuple[RandomAxis, ...]
    base: dict[str, Any] = field(repr=False, default_factory=dict)   # scenario data + sets
    text: str = field(repr=False, default="")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.grid)

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * max(1, self.samples)

    @property
    def n_runs(self) -> int:
        return self.n_points * len(self.allocators)

    def to_dict(self) -> dict[str, Any]:
        """The expanded spec (what ``_sweep.json`` holds and ``resume`` compares)."""
        return {"scenario": str(self.scenario), "allocators": list(self.allocators),
                "duration": self.duration, "seed": self.seed, "samples": self.samples,
                "set": self.sets,
                "grid": {a.key: list(a.values) for a in self.grid},
                "random": {a.key: {a.dist: [list(p) if isinstance(p, tuple) else p
                                            for p in a.params], "offset": a.offset}
                           for a in self.random},
                "n_runs": self.n_runs, "base": self.base}


def _field(key: str):
    from tiltalloc.alloc.scenario import SCENARIO_KEYS

    f = SCENARIO_KEYS.get(key)
    if f is None:
        import difflib

        close = difflib.get_close_matches(key, SCENARIO_KEYS, n=1)
        raise _err(f"unknown key {key!r}{' (did you mean ' + close[0] + '?)' if close else ''}"
                   f"; accepted: {', '.join(SCENARIO_KEYS)}")
    return f


def _components(base, key: str) -> int:
    """Number of components of ``key`` (0 for a scalar)."""
    f = _field(key)
    return len(base.get(key)) if f.kind == "floats" else 0


def _number(where: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise _err(f"{where}: {x!r} is not a finite number")
    return float(x)


def _grid_axis(base, key: str, raw: Any) -> GridAxis:
    f = _field(key)
    if isinstance(raw, dict):
        extra = set(raw) - {"start", "stop", "num"}
        if extra or set(raw) != {"start", "stop", "num"}:
            raise _err(f"grid axis {key!r}: expected a list or {{ start, stop, num }}, got "
                       f"keys {', '.join(sorted(raw)) or 'none'}")
        if f.kind not in ("float", "int"):
            raise _err(f"grid axis {key!r}: start/stop/num needs a numeric scalar key")
        a, b = _number(f"grid axis {key!r} start", raw["start"]), _number(
            f"grid axis {key!r} stop", raw["stop"])
        num = raw["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise _err(f"grid axis {key!r}: num = {num!r} must be an integer >= 1")
        values = [float(v) for v in np.linspace(a, b, num)]
        if f.kind == "int":
            values = [int(round(v)) for v in values]
    elif isinstance(raw, list):
        values = list(raw)
    else:
        raise _err(f"grid axis {key!r}: expected a list of values or {{ start, stop, num }}, "
                   f"got {raw!r}")
    if not values:
        raise _err(f"grid axis {key!r} has no values; give a non-empty list or "
                   "{ start, stop, num } with num >= 1")
    parsed = []
    for v in values:  # each value checked against the key's type and range
        sc = base.with_overrides({key: v})
        parsed.append(sc.get(key))
    return GridAxis(key, tuple(tuple(v) if isinstance(v, list) else v for v in parsed))


def _random_axis(base, key: str, raw: Any) -> RandomAxis:
    f = _field(key)
    if not isinstance(raw, dict):
        raise _err(f"random axis {key!r}: expected {{ uniform = [lo, hi] }}, "
                   f"{{ normal = [mean, std] }} or {{ choice = [...] }}, got {raw!r}")
    dists = [d for d in _DISTRIBUTIONS if d in raw]
    extra = set(raw) - set(_DISTRIBUTIONS) - {"offset"}
    if len(dists) != 1 or extra:
        raise _err(f"random axis {key!r}: give exactly one of uniform, normal, choice (and "
                   f"optionally offset = true); got {', '.join(sorted(raw)) or 'nothing'}")
    dist = dists[0]
    offset = raw.get("offset", False)
    if not isinstance(offset, bool):
        raise _err(f"random axis {key!r}: offset = {offset!r} must be true or false")
    p = raw[dist]
    n = _components(base, key)
    if dist == "choice":
        if offset:
            raise _err(f"random axis {key!r}: offset applies to uniform and normal only")
        if not isinstance(p, list) or not p:
            raise _err(f"random axis {key!r}: choice needs a non-empty list of values")
        params = tuple(GridAxis(key, _grid_axis(base, key, p).values).values)
        return RandomAxis(key, dist, params, False)
    if f.kind not in ("float", "floats"):
        raise _err(f"random axis {key!r}: {dist} needs a numeric key (this one takes "
                   f"{f.describe()}); use choice")
    what = "[lo, hi] with lo <= hi" if dist == "uniform" else "[mean, std] with std >= 0"

    def pair(q) -> tuple[float, float]:
        if not isinstance(q, list) or len(q) != 2:
            raise _err(f"random axis {key!r}: {dist} = {p!r} is not valid: expected {what}"
                       + (f", or {n} such pairs" if n else ""))
        a, b = (_number(f"random axis {key!r} {dist}", x) for x in q)
        if (dist == "uniform" and not a <= b) or (dist == "normal" and b < 0):
            raise _err(f"random axis {key!r}: {dist} = {p!r} is not valid: expected {what}")
        return a, b

    if n and isinstance(p, list) and p and all(isinstance(q, list) for q in p):
        if len(p) != n:
            raise _err(f"random axis {key!r}: {dist} has {len(p)} pairs, the key has {n} "
                       "components")
        params = tuple(pair(q) for q in p)
    else:
        params = (pair(p),) * max(1, n)
    axis = RandomAxis(key, dist, params, offset)
    if dist == "uniform":  # both ends of the box must be valid values of the key
        for end in (0, 1):
            base.with_overrides({key: _apply(base, axis, [q[end] for q in params])})
    return axis


def _apply(base, axis: RandomAxis, draw: list[float]) -> Any:
    """The key's value for a draw (one number per component)."""
    if axis.offset:
        cur = base.get(axis.key)
        if isinstance(cur, list):
            return [float(c) + d for c, d in zip(cur, draw, strict=True)]
        return float(cur) + draw[0]
    return list(draw) if isinstance(base.get(axis.key), list) else draw[0]


def load_spec(spec: str | os.PathLike | dict | SweepSpec) -> SweepSpec:
    """Read and validate a sweep spec: a TOML path, TOML text or a dict.

    Raises
    ------
    alloc.errors.ConfigError
        With one line naming the problem: an unknown key, an axis with no values, a
        distribution with wrong parameters, random axes with ``samples = 0`` ...
    """
    from tiltalloc.alloc import load_scenario

    from .compare import check_allocators

    if isinstance(spec, SweepSpec):
        return spec
    text = ""
    spec_dir = None
    if isinstance(spec, dict):
        raw = spec
    else:
        s = os.fspath(spec)
        p = Path(s)
        if "\n" not in s and "=" not in s:
            if not p.is_file():
                raise _err(f"cannot read the sweep spec {s}: no such file")
            text = p.read_text()
            spec_dir = p.resolve().parent
        else:
            text = s
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise _err(f"the sweep spec is not valid TOML: {exc}") from None
    unknown = [k for k in raw if k not in SPEC_KEYS]
    if unknown:
        raise _err(f"unknown key {unknown[0]!r} in the sweep spec; accepted: "
                   + ", ".join(SPEC_KEYS))
    if "scenario" not in raw:
        raise _err("the sweep spec needs scenario = NAME or PATH")
    if "allocators" not in raw:
        raise _err("the sweep spec needs allocators = [NAME, ...]")
    scen = raw["scenario"]
    if (isinstance(scen, str) and scen.endswith(".toml") and spec_dir is not None
            and not Path(scen).is_absolute() and (spec_dir / scen).is_file()):
        scen = str(spec_dir / scen)  # a path in the spec is relative to the spec's folder
    sc = load_scenario(scen)
    sets = raw.get("set", {})
    for name in ("set", "grid", "random"):
        if not isinstance(raw.get(name, {}), dict):
            raise _err(f"[{name}] must be a table of \"KEY\" = value")
    for k in sets:
        _field(k)
    if sets:
        sc = sc.with_overrides(dict(sets))
    allocs = raw["allocators"]
    if isinstance(allocs, str):
        allocs = [allocs]
    if not isinstance(allocs, list) or not all(isinstance(a, str) for a in allocs):
        raise _err(f"allocators = {allocs!r}: expected a list of names")
    names = tuple(check_allocators(sc, allocs))
    dur = raw.get("duration", sc.get("sim.duration"))
    dur = _number("duration", dur)
    if not dur > 0:
        raise _err(f"duration = {dur:g} must be > 0")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(f"seed = {seed!r} must be an integer >= 0")
    samples = raw.get("samples", 0)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
        raise _err(f"samples = {samples!r} must be an integer >= 0")
    for k in list(raw.get("grid", {})) + list(raw.get("random", {})):
        if k == "allocator.name":
            raise _err("allocator.name cannot be an axis; list the methods in allocators = "
                       "[...] (every run is done with each)")
    grid = tuple(_grid_axis(sc, k, v) for k, v in raw.get("grid", {}).items())
    rnd = tuple(_random_axis(sc, k, v) for k, v in raw.get("random", {}).items())
    dup = {a.key for a in grid} & {a.key for a in rnd}
    if dup:
        raise _err(f"key {sorted(dup)[0]!r} is both a grid and a random axis; give it once")
    if rnd and samples == 0:
        raise _err("random axes need samples >= 1 (draws per grid point); samples = 0 means "
                   "grid only")
    if samples and not rnd:
        raise _err(f"samples = {samples} without [random] axes would repeat identical runs; "
                   "add random axes or set samples = 0")
    return SweepSpec(scen, names, dur, seed, samples, dict(sets), grid, rnd,
                     base=json.loads(json.dumps(sc.data)), text=text)


# --- runs: index -> parameters -> row -----------------------------------------------------

def _columns_of(key: str, value: Any) -> list[tuple[str, Any]]:
    if isinstance(value, (list, tuple)):
        return [(f"{key}[{i}]", float(v)) for i, v in enumerate(value)]
    return [(key, value)]


class _Plan:
    """What a worker needs to turn run indices into rows (built once per worker)."""

    def __init__(self, d: dict[str, Any]):
        from tiltalloc.alloc.scenario import Scenario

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
        from tiltalloc.alloc import simulate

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


def _run_batch(spec_json: str, indices: tuple[int, ...]) -> list[dict[str, Any]]:
    """The task: the rows of ``indices`` (run in a worker)."""
    plan = _plan(spec_json)
    return [plan.row(i) for i in indices]


def _warm(spec_json: str, duration: float | None = None) -> float:
    """Compile or load every allocator's kernel (one short run each); the seconds taken."""
    from tiltalloc.alloc import simulate

    t0 = time.perf_counter()
    plan = _plan(spec_json)
    for name in plan.allocators:
        simulate(plan.base, name, duration=duration or plan.base.get("sim.dt"))
    return time.perf_counter() - t0


def _schema(spec: SweepSpec):
    import pyarrow as pa

    from tiltalloc.alloc.scenario import Scenario

    base = Scenario(json.loads(json.dumps(spec.base)))
    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
             "string": pa.string()}
    cols = [("index", pa.int64()), ("point", pa.int64()), ("allocator", pa.string())]
    for key in [a.key for a in spec.grid] + [a.key for a in spec.random]:
        f = _field(key)
        t = {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(),
             "str": pa.string(), "floats": pa.float64()}[f.kind]
        for name, _ in _columns_of(key, base.get(key)):
            cols.append((name, t))
    names = {c for c, _ in cols}
    cols += [(c, types[t]) for c, t in ROW_METRICS if c not in names]
    return pa.schema(cols)


# --- the engine ---------------------------------------------------------------------------

class _Cluster:
    """A Dask client on an embedded LocalCluster or an external scheduler; closes both."""

    def __init__(self, scheduler: str | None, workers: int | None):
        from distributed import Client, LocalCluster

        self.cluster = None
        for name in ("distributed", "tornado"):  # the cluster's chatter stays off the terminal
            logging.getLogger(name).setLevel(logging.ERROR)
        if scheduler is None:
            import dask

            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                # dashboard off; the scheduler's small HTTP server (health, metrics) on a
                # free port, not on 8787 where another cluster may sit and draw a warning
                self.cluster = LocalCluster(n_workers=workers or default_workers(),
                                            threads_per_worker=1, processes=True,
                                            dashboard_address=None,
                                            scheduler_kwargs={"dashboard_address": ":0"},
                                            # CRITICAL, not ERROR: a worker whose heartbeat
                                            # meets the scheduler already closed (Ctrl-C,
                                            # under load) logs an ERROR with a traceback;
                                            # what matters (a task that failed, a worker
                                            # lost for good) reaches the caller through the
                                            # futures and is reported there
                                            silence_logs=logging.CRITICAL)
            self.client = Client(self.cluster)
            self.where = f"a local cluster of {workers or default_workers()} worker processes"
        else:
            try:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise _err(f"cannot reach the Dask scheduler at {scheduler} within "
                           f"{CONNECT_TIMEOUT:g} s ({type(exc).__name__}); start one with "
                           "`dask scheduler` and `dask worker ADDRESS`, or omit --scheduler "
                           "for a local cluster") from None
            n = len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
            if n == 0:
                print(f"tiltalloc: the cluster at {scheduler} has no workers yet; waiting for "
                      "them (start some with `dask worker ADDRESS`)", file=sys.stderr)
            self.where = f"the cluster at {scheduler} ({n} workers at the start)"

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close(timeout=5)
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close(timeout=5)


def execute(fn: Callable, tasks: Iterable[tuple], on_result: Callable[[tuple, Any], int], *,
            scheduler: str | None = None, workers: int | None = None,
            in_process: bool = False, window: int | None = None,
            on_error: Callable[[tuple, BaseException], int] | None = None,
            total: int | None = None, initial: int = 0, progress: bool = False,
            desc: str = "runs", meanwhile: Callable[[], Any] | None = None,
            warm: Callable[[Any], Any] | None = None) -> str:
    """Run ``fn(*task)`` for each task, on Dask or in this process, as results come.

    Parameters
    ----------
    fn : callable
        Importable (by reference) in the workers.
    tasks : iterable of tuple
        Arguments of each call, taken as places in the window free up.
    on_result : callable
        ``on_result(task, result) -> runs done``, called in this process as each task
        completes (in completion order).
    scheduler, workers : see :func:`sweep`.
    in_process : bool
        Run here, one task after another (no cluster).
    window : int, optional
        Tasks in flight at once (default: all submitted at once); the rest wait, so that
        the driver's memory does not grow with the number of tasks.
    on_error : callable, optional
        ``on_error(task, exception) -> runs done`` for a task that failed for good (e.g.
        its workers kept dying: ``KilledWorker``); default: raise.
    total, initial, progress, desc : progress bar (runs, runs/s and the ETA, on stderr).
    meanwhile : callable, optional
        Other work overlapped with the tasks: called first when in process, else in a
        thread of this process while the cluster starts and runs; its exceptions propagate.
    warm : callable, optional
        ``warm(client)`` before any task of an external cluster (kernel cache).

    Returns
    -------
    str
        Where the work ran (for the summary line).
    """
    from tqdm import tqdm

    if total is None:
        total = len(tasks)  # type: ignore[arg-type]
    bar = tqdm(total=total, initial=initial, desc=desc,
               unit="run", disable=not progress, leave=False, smoothing=0.1)
    try:
        if in_process:
            if meanwhile is not None:
                meanwhile()
            for t in tasks:
                try:
                    res = fn(*t)
                except Exception as exc:
                    if on_error is None:
                        raise
                    bar.update(on_error(t, exc))
                    continue
                bar.update(on_result(t, res))
            return "this process"
        import threading

        from distributed import as_completed

        # the overlapped work starts now, beside the cluster's start-up (seconds)
        side: dict[str, Any] = {}

        def side_work():
            try:
                meanwhile()
            except BaseException as exc:  # noqa: BLE001 - re-raised in this thread below
                side["error"] = exc

        thread = None
        if meanwhile is not None:
            thread = threading.Thread(target=side_work, name="tiltalloc-meanwhile",
                                      daemon=True)
            thread.start()
        cl = _Cluster(scheduler, workers)
        flight: dict[str, tuple[Any, tuple]] = {}   # key -> (future, task): in flight only
        try:
            client = cl.client
            if warm is not None and scheduler is not None:
                warm(client)
            todo = iter(tasks)
            win = sys.maxsize if window is None else max(1, window)

            def submit(t):
                f = client.submit(fn, *t, pure=False)
                flight[f.key] = (f, t)
                return f

            ac = as_completed([submit(t) for t in itertools.islice(todo, win)])
            for fut in ac:
                _, t = flight.pop(fut.key)
                try:
                    res = fut.result()
                except Exception as exc:
                    if on_error is None:
                        raise
                    bar.update(on_error(t, exc))
                else:
                    bar.update(on_result(t, res))
                fut.release()
                nxt = next(todo, None)
                if nxt is not None:
                    ac.add(submit(nxt))
            if thread is not None:
                thread.join()
                if "error" in side:
                    raise side["error"]
            return cl.where
        except BaseException:
            with contextlib.suppress(Exception):
                cl.client.cancel([f for f, _ in flight.values()])
            raise
        finally:
            cl.close()
    finally:
        bar.close()


# --- output -------------------------------------------------------------------------------

def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    try:
        out["tiltalloc"] = md.version("tiltalloc")
    except md.PackageNotFoundError:
        out["tiltalloc"] = str(getattr(sys.modules.get("tiltalloc"), "__version__", "unknown"))
    for pkg in ("numpy", "scipy", "numba", "dask", "distributed", "pyarrow"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _prepare_out(out: Path, spec: SweepSpec, resume: bool) -> np.ndarray:
    """Check/create ``out``; the boolean mask of run indices already written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise _err(f"cannot write the sweep output --out {out}: "
                   f"{exc.strerror or type(exc).__name__}") from None
    done = np.zeros(spec.n_runs, dtype=bool)
    parts = sorted(out.glob("part-*.parquet"))
    meta = out / "_sweep.json"
    want = json.loads(json.dumps(spec.to_dict()))
    if parts:
        if not resume:
            raise _err(f"--out {out} already holds a sweep; pass --resume to finish it or "
                       "choose another directory")
        try:
            have = json.loads(meta.read_text())["spec"]
        except (OSError, ValueError, KeyError):
            raise _err(f"--out {out} has sweep rows but no readable _sweep.json; cannot "
                       "resume") from None
        if have != want:
            diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise _err(f"--resume: the spec differs from the one in {out} (in "
                       f"{', '.join(diff)}); use the same spec or another --out")
        import pyarrow.parquet as pq

        for p in parts:
            idx = pq.read_table(p, columns=["index"]).column(0).to_numpy()
            done[idx] = True
    for tmp in out.glob(".part-*.tmp"):  # a write cut short by a kill
        tmp.unlink()
    (out / "_spec.toml").write_text(spec.text or _as_toml(spec))
    (out / "_sweep.json").write_text(json.dumps(
        {"spec": want, "columns": [f.name for f in _schema(spec)]}, indent=1))
    (out / "_versions.json").write_text(json.dumps(_versions(), indent=1))
    return done


def _as_toml(spec: SweepSpec) -> str:
    d = spec.to_dict()
    lines = [f"scenario = {json.dumps(d['scenario'])}",
             f"allocators = {json.dumps(d['allocators'])}",
             f"duration = {d['duration']!r}", f"seed = {d['seed']}", f"samples = {d['samples']}"]
    for table in ("set", "grid"):
        if d[table]:
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {json.dumps(v)}" for k, v in d[table].items()]
    if d["random"]:
        lines.append("[random]")
        for k, v in d["random"].items():
            dist = next(x for x in _DISTRIBUTIONS if x in v)
            lines.append(f"{json.dumps(k)} = {{ {dist} = {json.dumps(v[dist])}, "
                         f"offset = {'true' if v['offset'] else 'false'} }}")
    return "\n".join(lines) + "\n"


def _write_part(out: Path, schema, rows: list[dict[str, Any]]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["index"])
    table = pa.Table.from_pylist(rows, schema=schema)
    name = f"part-{rows[0]['index']:09d}-{rows[-1]['index']:09d}.parquet"
    tmp = out / f".{name}.{uuid.uuid4().hex[:8]}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, out / name)
    return out / name


def _batches(missing: np.ndarray, size: int) -> Iterable[tuple[int, ...]]:
    """Consecutive missing indices, ``size`` at a time (lazily: memory flat)."""
    for s in range(0, missing.size, size):
        yield tuple(int(i) for i in missing[s:s + size])


# --- the result ---------------------------------------------------------------------------

@dataclass
class Sweep:
    """A finished (or interrupted) sweep: its directory, spec and summary numbers.

    The rows stay on disk; :meth:`rows` reads them (all, or some columns).
    """

    path: Path
    spec: SweepSpec
    n_runs: int
    n_written: int
    new_runs: int
    where: str
    wall_time: float
    batch_size: int
    failed_batches: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def complete(self) -> bool:
        return self.n_written == self.n_runs

    def rows(self, columns: Sequence[str] | None = None):
        """The rows as a ``pyarrow.Table`` sorted by ``index``."""
        import pyarrow.parquet as pq

        t = pq.read_table(self.path, columns=list(columns) if columns else None)
        if "index" in t.column_names:
            t = t.sort_by("index")
        return t

    def column(self, name: str) -> np.ndarray:
        return self.rows(["index", name]).column(name).to_numpy(zero_copy_only=False)

    def verdict_counts(self) -> dict[str, dict[str, int]]:
        """Verdict counts per allocator (counted by Arrow, not row by row)."""
        t = self.rows(["allocator", "verdict"]).group_by(["allocator", "verdict"]).aggregate(
            [([], "count_all")])
        out: dict[str, dict[str, int]] = {n: {} for n in self.spec.allocators}
        for a, v, c in zip(t.column("allocator").to_pylist(), t.column("verdict").to_pylist(),
                           t.column("count_all").to_pylist(), strict=True):
            out[a][v] = int(c)
        return out

    def quantiles(self, qs: Sequence[float] = (0.05, 0.25, 0.5, 0.75, 0.95)
                  ) -> dict[str, dict[str, list[float]]]:
        """Per allocator and metric: quantiles of the finite values (one column at a time)."""
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        out: dict[str, dict[str, list[float]]] = {n: {} for n in self.spec.allocators}
        for metric in _QUANTILE_METRICS:
            t = pq.read_table(self.path, columns=["allocator", metric])
            for n in self.spec.allocators:
                col = t.filter(pc.equal(t.column("allocator"), n)).column(metric)
                x = col.to_numpy(zero_copy_only=False).astype(float)
                x = x[np.isfinite(x)]
                out[n][metric] = ([float(v) for v in np.quantile(x, qs)] if x.size
                                  else [math.nan] * len(qs))
        return out

    def summary(self) -> str:
        """Verdict counts per allocator and metric quantiles, as text."""
        lines = [f"sweep {self.path}: {self.n_written} of {self.n_runs} runs written "
                 f"({self.new_runs} new, on {self.where}, batches of {self.batch_size}, "
                 f"{self.wall_time:.1f} s)"]
        if self.n_written == 0:
            return "\n".join(lines + ["interrupted: nothing written yet"] * self.interrupted)
        counts = self.verdict_counts()
        vs = list(M.VERDICTS) + ["failed"]
        wn = max(9, *(len(n) for n in counts))
        lines.append("verdicts:".ljust(wn + 2) + "".join(f"{v:>10}" for v in vs))
        for n, c in counts.items():
            lines.append(f"  {n:<{wn}}" + "".join(f"{c.get(v, 0):>10}" for v in vs))
        qs = self.quantiles()
        lines.append("quantiles (5 %, 25 %, 50 %, 75 %, 95 %) of the finite values:")
        for n, per in qs.items():
            for metric, q in per.items():
                lines.append(f"  {n:<{wn}} {metric:<14}" + "".join(
                    f" {v:>10.3g}" for v in q))
        if self.failed_batches:
            lines.append(f"{len(self.failed_batches)} batch(es) failed for good: "
                         f"{self.failed_batches[0]}; run again with --resume")
        if self.interrupted:
            lines.append("interrupted: the rows written are kept; --resume finishes the sweep")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        from tiltalloc.alloc.io import json_safe

        return json_safe({"path": str(self.path), "spec": self.spec.to_dict() | {"base": None},
                          "n_runs": self.n_runs, "n_written": self.n_written,
                          "verdicts": self.verdict_counts() if self.n_written else {},
                          "quantiles": self.quantiles() if self.n_written else {},
                          "failed_batches": self.failed_batches,
                          "interrupted": self.interrupted})

    def plot(self, metric: str = "final_error", fig=None):
        """A heat map of the median ``metric`` over a 2-D grid, a line over a 1-D grid, or
        the distribution of ``metric`` per allocator for a random sweep."""
        import matplotlib.pyplot as plt

        spec = self.spec
        n_alloc = len(spec.allocators)
        fig = fig or plt.figure(figsize=(4.2 * n_alloc, 3.6), layout="constrained")
        axes = fig.subplots(1, n_alloc, squeeze=False)[0]
        t = self.rows(["point", "allocator", metric])
        point = t.column("point").to_numpy()
        alloc = np.array(t.column("allocator").to_pylist(), dtype=object)
        val = np.asarray(t.column(metric).to_numpy(zero_copy_only=False), dtype=float)
        scalar = [a for a in spec.grid if not isinstance(a.values[0], tuple)]
        S = max(1, spec.samples)
        log = metric in ("final_error", "rms_error", "ise", "max_error")
        for ax, name in zip(axes, spec.allocators, strict=True):
            sel = alloc == name
            if len(spec.grid) == 2 and len(scalar) == 2 and not spec.random:
                grid = np.full(spec.shape, np.nan)
                grid.flat[point[sel] // S] = val[sel]
                z = np.log10(np.maximum(grid, 1e-300)) if log else grid
                im = ax.pcolormesh(np.arange(spec.shape[1] + 1), np.arange(spec.shape[0] + 1),
                                   z, shading="flat")
                ax.set_xticks(np.arange(spec.shape[1]) + 0.5,
                              [f"{v:.3g}" for v in spec.grid[1].values], fontsize=7)
                ax.set_yticks(np.arange(spec.shape[0]) + 0.5,
                              [f"{v:.3g}" for v in spec.grid[0].values], fontsize=7)
                ax.set_xlabel(spec.grid[1].key)
                ax.set_ylabel(spec.grid[0].key)
                fig.colorbar(im, ax=ax, label=("log10 " if log else "") + metric)
            elif len(spec.grid) == 1 and scalar and not spec.random:
                x = np.array(spec.grid[0].values, dtype=float)[point[sel] // S]
                o = np.argsort(x)
                ax.plot(x[o], val[sel][o], "o-")
                ax.set_xlabel(spec.grid[0].key)
                ax.set_ylabel(metric)
                if log:
                    ax.set_yscale("log")
            else:
                x = val[sel & np.isfinite(val)]
                if log:
                    x = np.log10(np.maximum(x, 1e-300))
                ax.hist(x, bins=40)
                ax.set_xlabel(("log10 " if log else "") + metric)
                ax.set_ylabel("runs")
            ax.set_title(name)
        return fig


# --- the entry point ----------------------------------------------------------------------

def _estimate_run(spec: SweepSpec) -> tuple[float, float]:
    """(warm-up seconds, seconds per run) measured here on run 0 of each allocator.

    A row costs a fixed part (the scenario's validation, the metrics: about 2 ms) plus a
    part per step, so two short probes (10 steps and up to 2000) give both; scaling one
    probe by the step count alone counted the fixed part five times over and made the
    batches five times too small.
    """
    spec_json = json.dumps(spec.to_dict())
    warm = _warm(spec_json)
    dt = _plan(spec_json).base.get("sim.dt")
    steps = max(1.0, spec.duration / dt)
    lengths = sorted({min(steps, 10.0), min(steps, 2000.0)})

    def best_of_two(n_steps: float, i: int) -> float:
        # a row's first call pays one-off costs (imports, first calls of the metrics)
        p = _plan(json.dumps(dataclasses.replace(spec, duration=n_steps * dt).to_dict()))
        best = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            p.row(i)
            best = min(best, time.perf_counter() - t0)
        return best

    per = 0.0
    for i in range(len(spec.allocators)):
        t = [best_of_two(n, i) for n in lengths]
        if len(t) == 1:
            per += t[0]
            continue
        slope = max(0.0, (t[1] - t[0]) / (lengths[1] - lengths[0]))
        per += t[0] + slope * (steps - lengths[0])
    return warm, per / len(spec.allocators)


def sweep(spec: str | os.PathLike | dict | SweepSpec, out: str | os.PathLike | None = None, *,
          scheduler: str | None = None, workers: int | None = None, resume: bool = False,
          batch_size: int | None = None, progress: bool = False,
          plot: str | os.PathLike | None = None) -> Sweep:
    """Run a sweep (see the module docstring) and write its rows under ``out``.

    Parameters
    ----------
    spec : path, TOML text, dict or SweepSpec
    out : path, optional
        Output directory; default ``<spec stem>-sweep`` (``sweep-out`` for a dict).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler; ``"local"`` forces the embedded
        LocalCluster and ``"inprocess"`` this process; default: a LocalCluster unless the
        work is estimated below :data:`IN_PROCESS_SECONDS`.
    workers : int, optional
        Worker processes of the LocalCluster (default one per core).
    resume : bool
        Finish the sweep in ``out``: run only the missing indices.
    batch_size : int, optional
        Runs per task; default about :data:`BATCH_SECONDS` of compute, at least three tasks
        per worker.
    progress : bool
        A progress bar on stderr (runs, runs/s, ETA).
    plot : path, optional
        Write :meth:`Sweep.plot` there at the end.

    Returns
    -------
    Sweep
    """
    t_start = time.perf_counter()
    sp = load_spec(spec)
    if out is None:
        stem = Path(os.fspath(spec)).stem if isinstance(spec, (str, os.PathLike)) and \
            "\n" not in os.fspath(spec) else "sweep"
        out = f"{stem}-sweep"
    out = Path(out)
    if plot is not None:
        from tiltalloc.alloc.io import check_output_path

        check_output_path(plot)
    if workers is not None and workers < 1:
        raise _err(f"workers = {workers} must be >= 1")
    if batch_size is not None and batch_size < 1:
        raise _err(f"batch_size = {batch_size} must be >= 1")
    if scheduler not in (None, "local", "inprocess") and "://" not in str(scheduler):
        raise _err(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT, local or inprocess")
    if scheduler not in (None, "local", "inprocess"):
        _check_scheduler(str(scheduler))
    done = _prepare_out(out, sp, resume)
    missing = np.flatnonzero(~done)
    schema = _schema(sp)
    spec_json = json.dumps(sp.to_dict())
    n_workers = workers or default_workers()
    # numba #4807: compile/load the kernels here, once, before any worker starts
    _, per_run = _estimate_run(sp) if missing.size else (0.0, 0.0)
    if scheduler in (None, "local", "inprocess"):
        in_process = (scheduler == "inprocess"
                      or (scheduler is None and missing.size * per_run < IN_PROCESS_SECONDS))
        address = None
    else:
        in_process, address = False, scheduler
    if batch_size is None:
        batch_size = max(1, round(BATCH_SECONDS / max(per_run, 1e-6)))
        if not in_process:  # at least three tasks per worker, so that they end together
            batch_size = min(batch_size, max(1, math.ceil(missing.size / (3 * n_workers))))
    written = int(done.sum())
    failed: list[str] = []
    interrupted = False

    def on_result(task, rows):
        nonlocal written
        _write_part(out, schema, rows)
        written += len(rows)
        return len(rows)

    def on_error(task, exc):
        failed.append(f"runs {task[1][0]}-{task[1][-1]}: {type(exc).__name__}: {exc}")
        return 0

    def warm(client):
        client.submit(_warm, spec_json, pure=False).result()

    where = ("this process" if in_process else f"the cluster at {address}" if address
             else f"a local cluster of {n_workers} worker processes")
    tasks = ((spec_json, b) for b in _batches(missing, batch_size))
    try:
        where = execute(_run_batch, tasks, on_result, scheduler=address, workers=n_workers,
                        in_process=in_process, window=2 * n_workers + 2, on_error=on_error,
                        total=sp.n_runs, initial=int(done.sum()), progress=progress,
                        desc="sweep", warm=warm)
    except KeyboardInterrupt:
        interrupted = True
    res = Sweep(out, sp, sp.n_runs, written, written - int(done.sum()), where,
                time.perf_counter() - t_start, batch_size, failed, interrupted)
    if plot is not None and written and not interrupted:
        import matplotlib.pyplot as plt

        fig = res.plot()
        fig.savefig(plot, dpi=120)
        plt.close(fig)
    if interrupted:
        raise _Interrupted(res)
    return res


def _check_scheduler(address: str) -> None:
    """Raise ConfigError unless a TCP connection to ``address`` opens within
    :data:`CONNECT_TIMEOUT` (retrying: a scheduler may be starting)."""
    import socket
    from urllib.parse import urlsplit

    u = urlsplit(address)
    if u.scheme not in ("tcp", "tls") or not u.hostname or not u.port:
        raise _err(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    deadline = time.monotonic() + CONNECT_TIMEOUT
    why = ""
    while True:
        try:
            with socket.create_connection((u.hostname, u.port),
                                          timeout=max(0.1, deadline - time.monotonic())):
                return
        except OSError as exc:
            why = exc.strerror or type(exc).__name__
        if time.monotonic() >= deadline:
            raise _err(f"cannot reach the Dask scheduler at {address} within "
                       f"{CONNECT_TIMEOUT:g} s ({why}); start one with `dask scheduler` and "
                       "`dask worker ADDRESS`, or omit --scheduler for a local cluster")
        time.sleep(0.2)


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; ``.sweep`` holds what was written."""

    def __init__(self, res: Sweep):
        super().__init__("sweep interrupted")
        self.sweep = res


def run_cli(args) -> int:
    """``tiltalloc sweep``: 0 when every row is written, 1 when batches are missing."""
    import signal

    def term(signum, frame):  # SIGTERM ends like Ctrl-C: cluster closed, rows kept
        raise KeyboardInterrupt

    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, term) if main_thread else None
    try:
        res = sweep(args.spec, args.out, scheduler=args.scheduler, workers=args.workers,
                    resume=args.resume, batch_size=args.batch_size,
                    progress=not args.no_progress, plot=args.plot)
    except _Interrupted as exc:
        print(exc.sweep.summary())
        raise KeyboardInterrupt from None
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)
    print(res.summary())
    if args.plot:
        print(f"wrote {args.plot}")
    return 0 if res.complete else 1
