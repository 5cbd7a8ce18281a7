"""Run one scenario with several allocators, in parallel, and tabulate the metrics.

``tiltalloc compare SCENARIO --allocators A,B,...`` is :func:`run_cli`; the report builds
its tables (and gets its time series) through :func:`run_many`.  Runs go to the engine
(:func:`tiltalloc.alloc.engine.execute`: Dask workers, or this process when the runs are
too short to pay for a cluster); a run that raises becomes a table row saying so, never a
crash.  Every number is computed by :mod:`tiltalloc.analysis.metrics`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tiltalloc.alloc import engine as E
from tiltalloc.alloc.allocators import available_allocators, make_allocator
from tiltalloc.alloc.errors import ConfigError, shorten
from tiltalloc.alloc.io import check_output_path as _check_writable
from tiltalloc.alloc.io import json_safe, write_text
from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.alloc.simulator import simulate, warm_runs
from tiltalloc.alloc.simulator.driver import check_size
from tiltalloc.alloc.status import Status

from . import metrics as M

__all__ = ["RunSpec", "RunOutcome", "Comparison", "run_many", "compare", "check_allocators",
           "run_cli", "default_workers", "runs_in_process", "STEP_SECONDS"]


@dataclass
class RunSpec:
    """One run to do: a scenario, an allocator and what to keep of it.

    Parameters
    ----------
    scenario : str or Scenario
        Built-in name, TOML path or a loaded scenario.
    allocator : str
        Registered allocator name.
    duration : float, optional
        Simulated time; default the scenario's ``sim.duration``.
    overrides : dict or list of ``"KEY=VALUE"``, optional
        Scenario overrides applied before the run.
    label : str, optional
        Row name in tables (default the allocator name).
    keep : int
        0: drop the time series; N > 0: return the result with its rows thinned to about N
        (every row of the first 20 s and the last 10 s, every k-th row between), to plot.
    timing_samples : int
        Problems timed for the allocation time per call (0: no timing).
    """

    scenario: Any
    allocator: str
    duration: float | None = None
    overrides: dict | list | None = None
    label: str | None = None
    keep: int = 0
    timing_samples: int = M.TIMING_SAMPLES

    @property
    def name(self) -> str:
        return self.label or self.allocator


@dataclass
class RunOutcome:
    """What a worker sends back: the spec, its metrics and (if kept) the thinned result."""

    spec: RunSpec
    metrics: M.RunMetrics
    result: Any = None


def default_workers(n_jobs: int) -> int:
    """Worker processes for ``n_jobs`` runs: the engine's policy, one per core, at most one
    per run."""
    return E.default_workers(n_jobs)


def _thin(result, keep: int, head: float = 20.0, tail: float = 10.0):
    """The result with about ``keep`` rows: every row of the first ``head`` and the last
    ``tail`` seconds (transient, end window), every k-th row between, and the last row."""
    n = len(result.data)
    if n <= keep:
        return result
    t = result["t"]
    edge = (t <= t[0] + head) | (t >= t[-1] - tail)
    middle = np.flatnonzero(~edge)
    k = max(1, math.ceil(middle.size / max(keep - int(edge.sum()), keep // 4)))
    idx = np.union1d(np.flatnonzero(edge), middle[::k])
    return dataclasses.replace(result, data=result.data[idx].copy())


def _run_one(spec: RunSpec) -> RunOutcome:
    """Do one run (in a worker process); any exception becomes a failed row."""
    duration = spec.duration
    try:
        sc = load_scenario(spec.scenario)
        if spec.overrides:
            sc = sc.with_overrides(spec.overrides)
        if duration is None:
            duration = float(sc.get("sim.duration"))
        res = simulate(sc, spec.allocator, duration=duration)
        if res.status == Status.INTERRUPTED:  # in this process: the comparison's interrupt
            raise KeyboardInterrupt  # (see sweep.plan): not a row, and not lost
        timing = (M.time_allocation(res, n_samples=spec.timing_samples)
                  if spec.timing_samples > 0 else None)
        m = M.compute_metrics(res, timing)
    except Exception as exc:  # noqa: BLE001 - a failing method is a row, not a crash
        name = getattr(spec.scenario, "name", str(spec.scenario))
        m = M.failed_metrics(name, spec.name, float(duration or math.nan),
                             f"{type(exc).__name__}: {exc}")
        return RunOutcome(spec, m, None)
    m.allocator = spec.name
    return RunOutcome(spec, m, _thin(res, spec.keep) if spec.keep > 0 else None)


#: estimated compute per simulated step [s] (compiled kernels; a Python allocator is slower)
STEP_SECONDS = 1.5e-6


def _estimate(specs: Sequence[RunSpec]) -> float:
    """Estimated compute time of the runs [s], from their step counts."""
    total = 0.0
    for sp in specs:
        dt = getattr(sp.scenario, "get", None)
        h = float(dt("sim.dt")) if callable(dt) else 0.01
        total += (sp.duration or 100.0) / h * STEP_SECONDS
    return total


def run_many(specs: Sequence[RunSpec], workers: int | None = None, progress: bool = False,
             desc: str = "runs", meanwhile: Callable[[], Any] | None = None,
             scheduler: str | None = None) -> list[RunOutcome]:
    """Do every run on the engine and return the outcomes in ``specs`` order.

    The runs go to :func:`tiltalloc.alloc.engine.execute`, one task per run (longest
    first): an embedded LocalCluster (one single-threaded worker process per core) or the
    cluster at ``scheduler``.  They run in this process instead when ``workers == 1``,
    when there is one run, or when their estimated compute (``STEP_SECONDS`` per step) is
    below :data:`tiltalloc.alloc.engine.IN_PROCESS_SECONDS`, because a cluster costs about
    that much to start.

    Parameters
    ----------
    specs : sequence of RunSpec
    workers : int, optional
        Worker processes; default :func:`default_workers`.  1 runs in this process.
    progress : bool
        A tqdm bar (on stderr) counting finished runs.
    desc : str
        The bar's label.
    meanwhile : callable, optional
        Called in this process once the runs are submitted (other work overlapped with
        the workers, e.g. the report's analyses); its exceptions propagate.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler.

    Returns
    -------
    list of RunOutcome
    """
    specs = list(specs)
    workers = default_workers(len(specs)) if workers is None else max(1, int(workers))
    out: list[RunOutcome | None] = [None] * len(specs)
    # longest runs first, so that the workers finish together
    order = sorted(range(len(specs)), key=lambda i: -(specs[i].duration or 0.0))
    in_process = runs_in_process(specs, workers, scheduler)
    if not in_process and scheduler is None:
        _warm(specs)  # numba #4807: compile here, once, before the workers start

    def done(task, outcome):
        out[task[0]] = outcome
        return 1

    def failed(task, exc):  # e.g. a worker killed too often (KilledWorker)
        i, sp = task
        name = getattr(sp.scenario, "name", str(sp.scenario))
        out[i] = RunOutcome(sp, M.failed_metrics(name, sp.name, float(sp.duration or math.nan),
                                                 f"{type(exc).__name__}: {exc}"))
        return 1

    E.execute(_run_indexed, [(i, specs[i]) for i in order], done,
              scheduler=E.INPROCESS if in_process else scheduler or E.LOCAL, workers=workers,
              on_error=failed, progress=progress, desc=desc, meanwhile=meanwhile)
    return out  # type: ignore[return-value]


def _run_indexed(i: int, spec: RunSpec) -> RunOutcome:
    return _run_one(spec)


def runs_in_process(specs: Sequence[RunSpec], workers: int, scheduler: str | None = None
                    ) -> bool:
    """Whether :func:`run_many` runs ``specs`` in this process (the rule in its docstring)."""
    if scheduler is None and len(specs) <= 1:
        return True
    return E.placement(scheduler, _estimate(specs), workers) == E.INPROCESS


def _warm(specs) -> None:
    """Compile or load each loop's kernel here (the missing ones in parallel processes),
    and run one step of each loop and allocator, before workers start."""
    runs = []
    for sp in specs:
        try:
            runs.append((load_scenario(sp.scenario), sp.allocator))
        except Exception:  # noqa: BLE001 - the run itself will report it as its row
            continue
    warm_runs(runs)


def check_allocators(scenario, names: Sequence[str]) -> list[str]:
    """Validate allocator names for a scenario's loop before anything runs.

    Raises
    ------
    tiltalloc.alloc.errors.UnknownAllocatorError
        For an unregistered name (the message lists the available ones).
    tiltalloc.alloc.errors.ConfigError
        For an empty list or a method that does not apply to the loop.
    """
    sc = load_scenario(scenario)
    if isinstance(names, (str, bytes)) or not isinstance(names, Sequence):
        raise TypeError(f"allocators = {shorten(names)}: expected a sequence of names, e.g. "
                        "['pinv', 'qp'] (a string is not split)")
    clean: list[str] = []
    for n in names:
        if not isinstance(n, str):
            raise TypeError(f"allocator {shorten(n)} in allocators: expected a name (str)")
        n = n.strip()
        if n and n not in clean:
            clean.append(n)
    if not clean:
        raise ConfigError("--allocators needs at least one name; available: "
                          + ", ".join(available_allocators(sc.loop.name)))
    for n in clean:
        make_allocator(n, loop=sc.loop.name, **sc.allocator_options())
    return clean


@dataclass
class Comparison:
    """The comparison of several allocators on one scenario."""

    scenario: str
    duration: float
    dt: float
    overrides: list[str]
    rows: list[M.RunMetrics]
    results: dict[str, Any] = field(default_factory=dict)
    workers: int = 1

    def table(self, timings: bool = True) -> str:
        """The table as text (see :func:`analysis.metrics.format_table`)."""
        title = (f"{self.scenario}: {self.duration:g} s at dt = {self.dt:g} s"
                 + (f", {' '.join(self.overrides)}" if self.overrides else "")
                 + f"; {len(self.rows)} runs "
                 + (f"on {self.workers} worker processes" if self.workers != 1
                    else "in one process"))
        notes = [f"tail = t >= {M._tail_start(self.duration):g} s (after the transient: "
                 "min(10 s, half the run)); effort = time mean over the whole run, and "
                 "over the tail; split = angle of the net thrust from the mid line; at "
                 "limit = time with a propeller at a limit"]
        if timings:
            notes.append(f"alloc med/worst = Python allocate() timed on {M.TIMING_SAMPLES} "
                         "states sampled from the run, best of "
                         f"{M.TIMING_REPEATS} calls each (includes call overhead); speed = "
                         "simulation steps per second of wall time in its worker")
        return (M.format_table(self.rows, timings=timings, title=title) + "\n"
                + "\n".join(notes))

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "duration": self.duration, "dt": self.dt,
                "overrides": self.overrides, "thresholds": M.thresholds(),
                "rows": [r.to_dict() for r in self.rows]}


def compare(scenario, allocators: Sequence[str], duration: float | None = None,
            overrides: dict | list | None = None, workers: int | None = None,
            progress: bool = False, keep: int = 0,
            timing_samples: int = M.TIMING_SAMPLES) -> Comparison:
    """Run ``scenario`` with each allocator and collect the metrics.

    Parameters
    ----------
    scenario : str or Scenario
    allocators : sequence of str
        Registered names (validated first, see :func:`check_allocators`).
    duration : float, optional
        Simulated time; default the scenario's.
    overrides : dict or list of ``"KEY=VALUE"``, optional
    workers : int, optional
        Worker processes (default one per core, at most one per allocator).
    progress : bool
        Show a progress bar.
    keep : int
        Keep thinned results (see :class:`RunSpec`) in ``Comparison.results``.
    timing_samples : int
        Problems timed per run for the allocation time per call.

    Returns
    -------
    Comparison
    """
    sc = load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(overrides)
    names = check_allocators(sc, allocators)
    if duration is not None and (isinstance(duration, bool)
                                 or not isinstance(duration, (int, float, np.integer,
                                                              np.floating))):
        raise TypeError(f"duration = {shorten(duration)}: expected a number of seconds")
    dur = float(duration if duration is not None else sc.get("sim.duration"))
    if not (math.isfinite(dur) and dur > 0):
        raise ConfigError(f"duration = {dur:g} is not valid: expected a finite number > 0")
    # every run's size against the simulator's ceilings, before any of them starts
    check_size(sc.with_overrides({"sim.duration": dur}))
    specs = [RunSpec(sc, n, dur, keep=keep, timing_samples=timing_samples) for n in names]
    w = default_workers(len(specs)) if workers is None else workers
    outs = run_many(specs, workers=w, progress=progress, desc=f"compare {sc.name}")
    if runs_in_process(specs, w):
        w = 1
    return Comparison(sc.name, dur, float(sc.get("sim.dt")), list(sc.overrides),
                      [o.metrics for o in outs],
                      {o.metrics.allocator: o.result for o in outs if o.result is not None},
                      workers=w)


def run_cli(args) -> int:
    """``tiltalloc compare``: validate everything, run, print the table, write JSON.

    Returns 0 when every run completed (whatever its verdict), 1 when a run failed.
    """
    if args.json:
        _check_writable(args.json)
    sc = load_scenario(args.scenario, args.sets)
    names = check_allocators(sc, args.allocators.split(","))
    quiet = getattr(args, "quiet", False)
    cmp = compare(sc, names, duration=args.duration,
                  progress=not args.no_progress and not quiet and sys.stderr.isatty())
    if not quiet:
        print(cmp.table())
    if args.json:
        write_text(args.json, json.dumps(json_safe(cmp.to_dict()), indent=1, allow_nan=False)
                   + "\n")
        if not quiet:
            print(f"wrote {args.json}")
    failed = [r for r in cmp.rows if r.error]
    if failed:
        print(f"tiltalloc: {len(failed)} run(s) failed: "
              + "; ".join(f"{r.allocator}: {r.error}" for r in failed), file=sys.stderr)
        return 1
    return 0
