"""Running a sweep: plan the batches, run them on the engine, write each as it comes."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from tiltalloc.alloc import engine as E
from tiltalloc.alloc.errors import ConfigError, shorten
from tiltalloc.alloc.io import check_output_path

from . import owner, store
from .plan import _plan, run_batch, warm
from .result import Sweep
from .spec import SweepSpec, load_spec

__all__ = ["sweep", "IN_PROCESS_SECONDS", "BATCH_SECONDS", "Interrupted"]

#: estimated compute time [s] under which work runs in this process (the engine's rule)
IN_PROCESS_SECONDS = E.IN_PROCESS_SECONDS
#: target compute time [s] of one task (batch of runs)
BATCH_SECONDS = 0.5


def _estimate_run(spec: SweepSpec) -> tuple[float, float]:
    """(warm-up seconds, seconds per run) measured here on run 0 of each allocator.

    A row costs a fixed part (the scenario's validation, the metrics: about 2 ms) plus a
    part per step, so two short probes (10 steps and up to 2000) give both; scaling one
    probe by the step count alone counted the fixed part five times over and made the
    batches five times too small.
    """
    spec_json = json.dumps(spec.to_dict())
    warm_seconds = warm(spec_json)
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
    return warm_seconds, per / len(spec.allocators)


def sweep(spec: str | os.PathLike | dict | SweepSpec, out: str | os.PathLike | None = None, *,
          scheduler: str | None = None, workers: int | None = None, resume: bool = False,
          batch_size: int | None = None, progress: bool = False,
          plot: str | os.PathLike | None = None) -> Sweep:
    """Run a sweep (see :mod:`tiltalloc.analysis.sweep`) and write its rows under ``out``.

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
    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out = {shorten(out)}: expected a path (str or os.PathLike)")
    owner.check_out_dir(out)  # before Path(): Path('') would be the working directory
    out = Path(out)
    if plot is not None:
        check_plot_path(plot)
    for name, v in (("workers", workers), ("batch_size", batch_size)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))):
            raise TypeError(f"{name} = {shorten(v)}: expected an integer >= 1 or None")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers = {workers} must be >= 1")
    if batch_size is not None and batch_size < 1:
        raise ConfigError(f"batch_size = {batch_size} must be >= 1")
    if scheduler == E.PROCESSES:
        raise ConfigError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT, local or "
                          "inprocess")
    E.check_scheduler(scheduler)
    try:
        out.mkdir(parents=True, exist_ok=True)  # the lock file lives inside
    except OSError as exc:
        raise ConfigError(f"cannot write the sweep output --out {out}: "
                          f"{exc.strerror or type(exc).__name__}") from None
    with owner.SweepLock(out) as lock:
        if lock.stale is not None:
            rec = lock.stale
            print(f"tiltalloc: warning: --out {out}: took over the lock of a sweep that is no "
                  f"longer running (pid {rec.get('pid', '?')} on {rec.get('host', '?')}, "
                  f"since {rec.get('started', '?')})", file=sys.stderr)
        return _run(sp, out, scheduler, workers, resume, batch_size, progress, plot, t_start)


def _run(sp, out, scheduler, workers, resume, batch_size, progress, plot, t_start) -> Sweep:
    """The body of :func:`sweep`, run while this process owns ``out``."""
    done = store.prepare_out(out, sp, resume)
    missing = np.flatnonzero(~done)
    schema = store.schema(sp)
    spec_json = json.dumps(sp.to_dict())
    n_workers = workers or E.default_workers()
    # numba #4807: compile/load the kernels here, once, before any worker starts
    _, per_run = _estimate_run(sp) if missing.size else (0.0, 0.0)
    where = E.placement(scheduler, missing.size * per_run, n_workers)
    in_process = where == E.INPROCESS
    if batch_size is None:
        batch_size = max(1, round(BATCH_SECONDS / max(per_run, 1e-6)))
        if not in_process:  # at least three tasks per worker, so that they end together
            batch_size = min(batch_size, max(1, math.ceil(missing.size / (3 * n_workers))))
        # never more than there is to run ("batches of 433" for 160 runs said nothing true)
        batch_size = min(batch_size, max(1, int(missing.size)))
    written = int(done.sum())
    failed: list[str] = []
    interrupted = False

    def on_result(task, rows):
        nonlocal written
        store.write_part(out, schema, rows)
        written += len(rows)
        return len(rows)

    def on_error(task, exc):
        failed.append(f"runs {task[1][0]}-{task[1][-1]}: {type(exc).__name__}: {exc}")
        return 0

    def warm_cluster(client):
        client.submit(warm, spec_json, pure=False).result()

    tasks = ((spec_json, b) for b in store.batches(missing, batch_size))
    try:
        where = E.execute(run_batch, tasks, on_result, scheduler=where, workers=n_workers,
                          window=2 * n_workers + 2, on_error=on_error, total=sp.n_runs,
                          initial=int(done.sum()), progress=progress, desc="sweep",
                          warm=warm_cluster)
    except KeyboardInterrupt:
        interrupted = True
    res = Sweep(out, sp, sp.n_runs, written, written - int(done.sum()), where,
                time.perf_counter() - t_start, batch_size, failed, interrupted)
    if plot is not None and written and not interrupted:
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

        fig = res.plot()
        fig.savefig(plot, dpi=120)
        plt.close(fig)
    if interrupted:
        raise Interrupted(res)
    return res


#: the figure formats ``--plot`` writes (matplotlib's, by the file's suffix)
PLOT_FORMATS = ("png", "pdf", "svg")


def check_plot_path(plot) -> None:
    """``--plot``'s path and format, checked before any run (matplotlib would find an unknown
    suffix only once the sweep is done)."""
    check_output_path(plot)
    suffix = Path(os.fspath(plot)).suffix.lower().lstrip(".")
    if suffix not in PLOT_FORMATS:
        raise ConfigError(f"--plot {os.fspath(plot)}: unknown figure format "
                          f"{('.' + suffix) if suffix else '(no suffix)'}; accepted: "
                          + ", ".join("." + f for f in PLOT_FORMATS))


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; ``.sweep`` holds what was written."""

    def __init__(self, res: Sweep):
        super().__init__("sweep interrupted")
        self.sweep = res

