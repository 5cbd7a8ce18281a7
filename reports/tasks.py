"""The report's work: every distinct run, analysis and figure of its pages, as tasks on
the engine.

Every distinct run and job of every page is done once, the costliest ready task first, in
worker processes forked from this one (:mod:`tiltalloc.alloc.engine`, ``"processes"``:
they inherit the imports and compiled kernels :func:`preload` loaded); a page's figure is
drawn, in a worker, as soon as its runs are done, while the rest still runs.
:func:`execute_run` is the one place a run is started.  An interrupt ends the workers at
once (the engine's interrupt policy); the document is written only after all of it.
"""

from __future__ import annotations

import dataclasses
import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tiltalloc.alloc import engine as E
from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.alloc.simulator import warm_runs
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis.compare import RunOutcome, RunSpec, run_many

from .figures import svg_bytes
from .pages import Page, PageData, ReportConfig

__all__ = ["execute_run", "run_key", "Task", "tasks_of", "preload", "execute", "page_data"]


def execute_run(spec: RunSpec) -> RunOutcome:
    """Do one simulation of the report (in whichever process calls it).

    The one place the report starts a run: through :func:`tiltalloc.analysis.compare.run_many`
    in the calling process (a task already runs in one of the engine's workers), so its
    metrics are those of ``tiltalloc compare``.
    """
    return run_many([spec], workers=1)[0]


def run_key(spec: RunSpec) -> str:
    ov = spec.overrides
    if isinstance(ov, dict):
        ov = sorted(ov.items())
    return repr(("run", spec.scenario, spec.allocator, spec.duration, ov, spec.label,
                 spec.keep, spec.timing_samples))


@dataclass
class Task:
    key: str
    kind: str                 # run | job | figure
    label: str
    cost: float
    payload: Any = None
    deps: tuple[str, ...] = ()
    page: Page | None = None
    seconds: float = 0.0


def _do(kind: str, payload: Any) -> tuple[Any, float]:
    """Do one task (in a worker process, or inline): its result and its wall time."""
    t0 = time.perf_counter()
    out = _do_task(kind, payload)
    return out, time.perf_counter() - t0


def _do_task(kind: str, payload: Any) -> Any:
    if kind == "run":
        return execute_run(payload)
    if kind == "job":
        return payload.call()
    func, data = payload
    fig = func(data)
    if fig is None or isinstance(fig, bytes):
        return fig
    return svg_bytes(fig)


def _light(page: Page) -> Page:
    """The page without its Typst callables (closures do not pickle to a worker)."""
    return dataclasses.replace(page, caption="", body=None)


def page_data(page: Page, cfg: ReportConfig, results: dict[str, Any]) -> PageData:
    runs = {label: results[run_key(spec)] for label, spec in page.runs}
    jobs = {j.label: results[j.key] for j in page.jobs}
    return PageData(page, cfg, runs, jobs)


def tasks_of(pages: list[Page]) -> dict[str, Task]:
    tasks: dict[str, Task] = {}
    for p in pages:
        deps = []
        for _, spec in p.runs:
            k = run_key(spec)
            deps.append(k)
            if k not in tasks:
                cost = 0.05 + (spec.duration or 10.0) * (2.0 if spec.scenario == "fl4"
                                                         else 1.0) / 1000.0
                tasks[k] = Task(k, "run", f"{spec.scenario} {spec.name} {spec.duration:g} s",
                                 cost, spec)
        for j in p.jobs:
            deps.append(j.key)
            if j.key not in tasks:
                tasks[j.key] = Task(j.key, "job", j.label, j.cost, j)
        if p.figure is not None:
            k = "figure:" + p.key
            tasks[k] = Task(k, "figure", f"figure {p.key}", 1.5, None, tuple(deps), p)
    return tasks


def preload(tasks: dict[str, Task], workers: int) -> None:
    """Import what the tasks import and load the compiled kernels, once, before forking.

    Forked workers inherit all of it: two workers no longer import control, cvxpy and
    matplotlib twice, nor load (cold: compile) the same numba kernels each.  A preload that
    fails is harmless: the task does the same again and reports its own error.
    """
    import matplotlib  # deferred: matplotlib, preloaded here for the figure tasks

    matplotlib.use("Agg", force=False)
    import matplotlib.backends.backend_svg  # noqa: F401 - deferred: matplotlib, as above
    import matplotlib.figure  # noqa: F401

    # the runs' kernels, one per loop, and the pieces the analyses step from Python
    # (ClosedLoop: the problem, the plant, the allocator): loaded here once -- the missing
    # ones compiled in parallel processes -- not in every worker at the same time
    # (concurrent cache writes: numba #4807)
    runs = []
    for t in tasks.values():
        try:
            if t.kind == "job":
                mod = dict(t.payload.kwargs).get("module")
                if mod:
                    importlib.import_module(mod)
            elif t.kind == "run":
                runs.append((load_scenario(t.payload.scenario), t.payload.allocator))
        except Exception:  # noqa: BLE001 - see the docstring
            pass
    try:
        warm_runs(runs, closed_loop=True, processes=workers)
    except Exception:  # noqa: BLE001 - see the docstring
        pass


def execute(tasks: dict[str, Task], cfg: ReportConfig, workers: int,
             on_done: Callable[[Task], None], times: dict[str, float] | None = None
             ) -> dict[str, Any]:
    """Every task, dependencies first, the costliest ready task first (``times`` receives
    the preload's seconds: imports and kernels, before the workers fork)."""
    times = {} if times is None else times
    results: dict[str, Any] = {}
    pending = dict(tasks)

    def ready() -> list[Task]:
        r = [t for t in pending.values() if all(d in results for d in t.deps)]
        return sorted(r, key=lambda t: -t.cost)

    def payload(t: Task):
        if t.kind != "figure":
            return t.payload
        return (t.page.figure, page_data(_light(t.page), cfg, results))

    parallel = workers > 1 and E.forks()
    if parallel:
        t0 = time.perf_counter()
        preload(tasks, workers)
        times["preload"] = time.perf_counter() - t0
    running: dict[Any, Task] = {}
    with E.Engine(E.PROCESSES if parallel else E.INPROCESS, workers) as eng:
        while pending or running:
            # keep the workers busy, but submit no more than they can start: a figure
            # that became ready meanwhile must not queue behind long runs
            for t in ready():
                if len(running) >= workers:
                    break
                del pending[t.key]
                running[eng.submit(_do, t.kind, payload(t))] = t
            for fut in eng.wait(running):
                t = running.pop(fut)
                try:
                    results[t.key], t.seconds = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed
                    results[t.key] = _failed(t, exc)
                on_done(t)
    return results


def _failed(t: Task, exc: BaseException) -> Any:
    msg = f"{type(exc).__name__}: {exc}"
    if t.kind == "run":
        sp = t.payload
        return RunOutcome(sp, M.failed_metrics(str(sp.scenario), sp.name,
                                               float(sp.duration or 0.0), msg))
    if t.kind == "job":
        return {"ok": False, "error": msg, "call": t.label}
    return None


