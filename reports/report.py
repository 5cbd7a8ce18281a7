"""The PDF report: the paper's experiments beside the other allocators, tables, analyses.

:func:`build_report` runs everything on the built-in scenarios (no other input) and writes
one PDF, typeset by Typst.  What it holds is data (:mod:`reports.pages`): numbered sections
-- methods, experiments, comparison, analysis, sweeps (once registered), speed, findings --
each with its pages; the outline becomes the PDF's bookmarks.  Every page is A4 (landscape
where a page's figure needs it).

How it runs: every distinct run and job of every page is done once, in worker processes
(:func:`execute_run` is the one place a run is started, so the engine can be swapped), the
longest first; a page's figure is drawn, in a worker, as soon as its runs are done, while the
rest still runs; then this process writes the Typst source and compiles it.  One progress
bar covers all of it.

Determinism: with ``SOURCE_DATE_EPOCH`` set the PDF's dates come from it and the speed page
holds no measurement, so two builds give byte-identical files.  The PDF is written to a
temporary file beside the target and moved into place with :func:`os.replace` when complete:
an interrupted or failed run leaves no PDF at the target.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import importlib
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltalloc.analysis.compare import RunOutcome, RunSpec, default_workers, run_many

from . import typeset as TS
from .pages import (
    PLOT_ROWS,
    REPORT_ALLOCATORS,
    SECTIONS,
    Experiment,
    Job,
    Page,
    PageData,
    ReportConfig,
    analysis_plan,
    collect_pages,
    plan,
    sweep_plan,
)

__all__ = ["Experiment", "ReportInfo", "build_report", "report", "plan", "analysis_plan",
           "sweep_plan",
           "count_pdf_pages", "source_date", "git_describe", "execute_run",
           "REPORT_ALLOCATORS", "PLOT_ROWS", "Job", "Page", "PageData"]


@dataclass
class ReportInfo:
    """What :func:`build_report` did: the file, its pages and the measured numbers.

    ``pages`` are the report's page titles in order (a long page may fill more than one
    sheet: ``n_sheets`` counts those); ``tables`` maps a table's key to its columns, the
    rows of numbers it came from and the cells as printed.
    """

    path: Path
    pages: list[str]
    quick: bool
    deterministic: bool
    outcomes: dict[str, list[RunOutcome]]
    analyses: dict[str, dict[str, Any]]
    findings: list[str]
    times: dict[str, float] = field(default_factory=dict)
    tables: dict[str, Any] = field(default_factory=dict)
    sections: list[str] = field(default_factory=list)
    n_sheets: int = 0


# --- provenance ---------------------------------------------------------------------------

def source_date() -> tuple[_dt.datetime, bool]:
    """The report's date and whether it came from ``SOURCE_DATE_EPOCH``."""
    sde = os.environ.get("SOURCE_DATE_EPOCH")
    if sde:
        try:
            return _dt.datetime.fromtimestamp(int(sde), _dt.UTC), True
        except (ValueError, OverflowError, OSError):
            from tiltalloc.alloc.errors import ConfigError

            raise ConfigError(f"SOURCE_DATE_EPOCH={sde!r} is not a Unix time in seconds"
                              ) from None
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0), False


def git_describe() -> str:
    """Commit of the tiltalloc source tree (``unknown`` outside a git checkout).

    Looks where the package runs from (an editable install), then in the working directory
    (``pip install .`` run from the clone), accepting a tree only if its ``pyproject.toml``
    is tiltalloc's.
    """
    for root in (Path(__file__).resolve().parent.parent, Path.cwd()):
        try:
            if 'name = "tiltalloc"' not in (root / "pyproject.toml").read_text():
                continue
            sha = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                                 capture_output=True, text=True, timeout=10, check=True
                                 ).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                    "--untracked-files=no"], capture_output=True, text=True,
                                   timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            continue
        if sha:
            return sha + (" (with local changes)" if dirty else "")
    return "unknown (not run from a git checkout)"


def _versions() -> list[str]:
    out = [f"Python {platform.python_version()}"]
    for mod in ("numpy", "scipy", "numba", "matplotlib", "control", "typst"):
        try:
            m = importlib.import_module(mod)
            v = getattr(m, "__version__", None)
            if v is None:
                from importlib.metadata import version

                v = version(mod)
            out.append(f"{mod} {v}")
        except Exception:  # noqa: BLE001
            out.append(f"{mod} missing")
    return out


def count_pdf_pages(path: str | Path) -> int:
    """Number of sheets of a PDF (pypdf)."""
    import pypdf

    return len(pypdf.PdfReader(str(path)).pages)


# --- doing the work -----------------------------------------------------------------------

def execute_run(spec: RunSpec) -> RunOutcome:
    """Do one simulation of the report (in whichever process calls it).

    The one place the report starts a run: through the comparison engine, so its metrics
    are those of ``tiltalloc compare``; swapping the engine means changing this function.
    """
    return run_many([spec], workers=1)[0]


def _run_key(spec: RunSpec) -> str:
    ov = spec.overrides
    if isinstance(ov, dict):
        ov = sorted(ov.items())
    return repr(("run", spec.scenario, spec.allocator, spec.duration, ov, spec.label,
                 spec.keep, spec.timing_samples))


@dataclass
class _Task:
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
    from .figures import svg_bytes

    return svg_bytes(fig)


def _light(page: Page) -> Page:
    """The page without its Typst callables (closures do not pickle to a worker)."""
    return dataclasses.replace(page, caption="", body=None)


def _page_data(page: Page, cfg: ReportConfig, results: dict[str, Any]) -> PageData:
    runs = {label: results[_run_key(spec)] for label, spec in page.runs}
    jobs = {j.label: results[j.key] for j in page.jobs}
    return PageData(page, cfg, runs, jobs)


def _tasks(pages: list[Page]) -> dict[str, _Task]:
    tasks: dict[str, _Task] = {}
    for p in pages:
        deps = []
        for _, spec in p.runs:
            k = _run_key(spec)
            deps.append(k)
            if k not in tasks:
                cost = 0.05 + (spec.duration or 10.0) * (2.0 if spec.scenario == "fl4"
                                                         else 1.0) / 1000.0
                tasks[k] = _Task(k, "run", f"{spec.scenario} {spec.name} {spec.duration:g} s",
                                 cost, spec)
        for j in p.jobs:
            deps.append(j.key)
            if j.key not in tasks:
                tasks[j.key] = _Task(j.key, "job", j.label, j.cost, j)
        if p.figure is not None:
            k = "figure:" + p.key
            tasks[k] = _Task(k, "figure", f"figure {p.key}", 1.5, None, tuple(deps), p)
    return tasks


def _preload(tasks: dict[str, _Task], workers: int) -> None:
    """Import what the tasks import and load the compiled kernels, once, before forking.

    Forked workers inherit all of it: two workers no longer import control, cvxpy and
    matplotlib twice, nor load (cold: compile) the same numba kernels each.  A preload that
    fails is harmless: the task does the same again and reports its own error.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.backends.backend_svg  # noqa: F401
    import matplotlib.figure  # noqa: F401

    from tiltalloc.alloc import load_scenario
    from tiltalloc.alloc.simulator import warm_runs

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


def _execute(tasks: dict[str, _Task], cfg: ReportConfig, workers: int,
             on_done: Callable[[_Task], None], times: dict[str, float] | None = None
             ) -> dict[str, Any]:
    """Every task, dependencies first, the costliest ready task first (``times`` receives
    the preload's seconds: imports and kernels, before the workers fork)."""
    times = {} if times is None else times
    results: dict[str, Any] = {}
    pending = dict(tasks)

    def ready() -> list[_Task]:
        r = [t for t in pending.values() if all(d in results for d in t.deps)]
        return sorted(r, key=lambda t: -t.cost)

    def payload(t: _Task):
        if t.kind != "figure":
            return t.payload
        return (t.page.figure, _page_data(_light(t.page), cfg, results))

    if workers <= 1:
        while pending:
            t = ready()[0]
            del pending[t.key]
            results[t.key], t.seconds = _do(t.kind, payload(t))
            on_done(t)
        return results

    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    fork = "fork" in mp.get_all_start_methods()
    if fork:
        t0 = time.perf_counter()
        _preload(tasks, workers)
        times["preload"] = time.perf_counter() - t0
    ctx = mp.get_context("fork" if fork else "spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                               initializer=_init_worker)
    running: dict[Any, _Task] = {}
    try:
        while pending or running:
            # keep the workers busy, but submit no more than they can start: a figure
            # that became ready meanwhile must not queue behind long runs
            for t in ready():
                if len(running) >= workers:
                    break
                del pending[t.key]
                running[pool.submit(_do, t.kind, payload(t))] = t
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done:
                t = running.pop(fut)
                try:
                    results[t.key], t.seconds = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed
                    results[t.key] = _failed(t, exc)
                on_done(t)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def _init_worker() -> None:
    """A report worker: interrupts end it at once and quietly, and its BLAS runs on one
    thread.

    The parent handles the interrupt (it stops the workers and leaves no half-written
    PDF); a worker forked from a CLI would otherwise run the CLI's inherited handler and
    print a traceback while it waits for work.  The workers already fill the cores, and
    OpenBLAS's own threads on the analyses' small matrices only competed with them (10 %
    more CPU for the same work, measured).
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, OSError):
            signal.signal(sig, signal.SIG_DFL)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
    except Exception:  # noqa: BLE001 - a speed setting; the work is the same without it
        pass


def _failed(t: _Task, exc: BaseException) -> Any:
    msg = f"{type(exc).__name__}: {exc}"
    if t.kind == "run":
        from tiltalloc.analysis import metrics as M

        sp = t.payload
        return RunOutcome(sp, M.failed_metrics(str(sp.scenario), sp.name,
                                               float(sp.duration or 0.0), msg))
    if t.kind == "job":
        return {"ok": False, "error": msg, "call": t.label}
    return None


# --- the document -------------------------------------------------------------------------

def _date_markup(d: _dt.datetime) -> str:
    return (f"datetime(year: {d.year}, month: {d.month}, day: {d.day}, hour: {d.hour}, "
            f"minute: {d.minute}, second: {d.second})")


def _title_page(info: dict[str, Any], pages: list[Page]) -> str:
    from tiltalloc.alloc import load_scenario

    T = TS
    runs = {}
    for p in pages:
        for label, spec in p.runs:
            runs.setdefault(_run_key(spec), (p, label, spec))
    by_scen: dict[str, list[str]] = {}
    for _, label, spec in runs.values():
        by_scen.setdefault(spec.scenario, []).append(f"{label} {spec.duration:g} s")
    scen_lines = []
    for name in by_scen:
        try:
            sc = load_scenario(name)
            what = f"loop {sc.loop.name}, dt = {sc.get('sim.dt'):g} s"
        except Exception:  # noqa: BLE001
            what = "?"
        scen_lines.append(f"*`{name}`* ({T.text(what)}): " + T.text(", ".join(by_scen[name])))
    return (
        "#align(center)[#v(2.5cm)#text(size: 20pt, weight: \"bold\")[tiltalloc report]"
        "#v(0.4em)#text(size: 12pt)[Control allocation in feedback-linearisation loops of "
        "the planar tilt vehicle]#v(0.6em)#text(size: 10pt)[Shen & Tsuchiya, _State Drift "
        "and Gait Plan in Feedback Linearization Control of a Tilt Vehicle_: reproduced, "
        "and compared with other allocators]#v(1.5cm)]\n"
        + T.table([T.Column("", "", "v", str, align="left")],
                  [{"name": k, "v": v} for k, v in (
                      ("tiltalloc", info["version"]), ("git commit", info["commit"]),
                      ("date", f"{info['date']} ({info['date_source']})"),
                      ("mode", "quick (short long runs, for CI)" if info["quick"] else
                       "full"),
                      ("software", ", ".join(info["versions"])),
                      ("typesetting", "Typst (typst package), figures by matplotlib (SVG)"))],
                  first="", caption="")[0]
        + "\n*Scenario set* (the built-in scenarios; every parameter in section Methods):\n"
        + T.bullets(scen_lines, raw=True)
        + "\n#pagebreak()\n#outline(depth: 2, indent: auto)\n")


def _scenario_table() -> str:
    from tiltalloc.alloc import load_scenario
    from tiltalloc.alloc.scenario import SCENARIO_KEYS

    names = ("fl3", "gait", "fl4")
    flat = [load_scenario(n).flat() for n in names]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.10g}"
        if isinstance(v, list):
            return ", ".join(f"{x:g}" if isinstance(x, (int, float)) else str(x) for x in v)
        return str(v)

    cols = [TS.Column(n, "", n, str, align="left") for n in names]
    rows = [{"name": k, **{n: fmt(f.get(k, "")) for n, f in zip(names, flat, strict=True)}}
            for k in SCENARIO_KEYS]
    src, _ = TS.table(cols, rows, first="key", caption="Every parameter of the built-in "
                      "scenarios (`tiltalloc scenarios --show NAME`).", font_size="7pt")
    return src


def _page_markup(page: Page, data: PageData, fig_path: str | None, first_in: Any) -> str:
    parts = []
    if first_in is not None:
        parts.append(TS.heading(first_in.title, 1))
        if first_in.intro:
            parts.append(f"\n{first_in.intro}\n")
    parts.append(TS.heading(page.title, 2))
    if fig_path is not None:
        cap = page.caption(data) if callable(page.caption) else page.caption
        height = "84%" if page.landscape and first_in is None else (
            "76%" if page.landscape else None)
        parts.append(TS.figure(fig_path, cap, raw_caption=True,
                               width="100%" if height is None else "auto",
                               height=height))
    if page.body is not None:
        parts.append(page.body(data))
    inner = "".join(parts)
    if page.landscape:
        return f"\n#landscape[{inner}]\n"
    if page.new_sheet or first_in is not None:
        return f"\n#pagebreak(weak: true)\n{inner}\n"
    return f"\n#v(1.2em)\n{inner}\n"


def _document(info: dict[str, Any], pages: list[Page], datas: dict[str, PageData],
              figs: dict[str, str]) -> tuple[str, list[str]]:
    src = [f'#import "report.typ": *\n#show: report-setup.with(title: "tiltalloc report", '
           f"date: {_date_markup(info['date_obj'])})\n", _title_page(info, pages)]
    seen: set[str] = set()
    sections = []
    for p in pages:
        sec = next(s for s in SECTIONS if s.key == p.section)
        first = None
        if sec.key not in seen:
            seen.add(sec.key)
            sections.append(sec.title)
            first = sec
        src.append(_page_markup(p, datas[p.key], figs.get(p.key), first))
        if p.key == "methods":
            src.append("\n#pagebreak(weak: true)\n" + TS.heading("Scenario parameters", 2)
                       + _scenario_table())
    return "".join(src), sections


# --- progress -----------------------------------------------------------------------------

class _Progress:
    """One bar on stderr over every task and the typesetting (only on a terminal)."""

    def __init__(self, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            tqdm.monitor_interval = 0  # no monitor thread: the pool forks
            # a terminal that reports no size (some ptys) would get no bar at all
            size = shutil.get_terminal_size((80, 24))
            self.bar = tqdm(total=1, desc="report", unit="step", leave=False,
                            ncols=min(100, size.columns or 80), nrows=size.lines or 24,
                            mininterval=0.2,
                            bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{elapsed}] "
                                       "{postfix}", file=sys.stderr)
            self.bar.set_postfix_str("planning")

    def total(self, n: int) -> None:
        if self.bar is not None:
            self.bar.total = n
            self.bar.refresh()

    def step(self, what: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(what, refresh=False)
            self.bar.update(1)

    def note(self, what: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(what)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- the report ---------------------------------------------------------------------------

def build_report(out: str | Path = "tiltalloc-report.pdf", quick: bool = False,
                 progress: bool = False, workers: int | None = None,
                 log: Callable[[str], None] | None = None,
                 png_dir: str | Path | None = None,
                 source_dir: str | Path | None = None) -> ReportInfo:
    """Run the experiments and analyses and write the PDF report.

    Parameters
    ----------
    out : str or Path
        Target path; written atomically (temporary file in the same directory, then
        :func:`os.replace`).
    quick : bool
        Shorter long runs and fewer saturation samples (same pages), for CI.
    progress : bool
        One progress bar (stderr) over every run, analysis, figure and the typesetting.
    workers : int, optional
        Worker processes (default one per core); 1 does everything in this process.
    log : callable, optional
        Receives the closing line (the CLI prints it).
    png_dir : str or Path, optional
        Also write every sheet as ``page-NN.png`` there (for documentation).
    source_dir : str or Path, optional
        Keep the Typst source and the SVG figures there (to inspect or edit the layout).

    Returns
    -------
    ReportInfo
    """
    t_start = time.perf_counter()
    bar = _Progress(progress)
    try:
        return _build(Path(out), quick, bar, workers, log or (lambda s: None), png_dir,
                      source_dir, t_start)
    finally:
        bar.close()


def _build(out: Path, quick: bool, bar: _Progress, workers: int | None, say, png_dir,
           source_dir, t_start: float) -> ReportInfo:
    from tiltalloc.alloc import __version__

    if not out.resolve().parent.is_dir() or out.is_dir():
        from tiltalloc.alloc.errors import ConfigError

        raise ConfigError(f"cannot write {out}: "
                          + ("it is a directory" if out.is_dir() else
                             f"directory {out.resolve().parent} does not exist"))
    date, from_sde = source_date()
    cfg = ReportConfig(quick=quick, deterministic=from_sde)
    pages = collect_pages(cfg)
    tasks = _tasks(pages)
    bar.total(len(tasks) + 1)
    times: dict[str, float] = {"plan": time.perf_counter() - t_start}
    busy: dict[str, float] = {"run": 0.0, "job": 0.0, "figure": 0.0}

    def done(t: _Task) -> None:
        busy[t.kind] += t.seconds  # time inside the tasks, summed over the workers
        times[f"done_{t.kind}"] = time.perf_counter() - t_start  # last one finished at
        bar.step(t.label)

    n = default_workers(len(tasks)) if workers is None else max(1, int(workers))
    t0 = time.perf_counter()
    results = _execute(tasks, cfg, n, done, times)
    times["work"] = time.perf_counter() - t0

    datas = {p.key: _page_data(p, cfg, results) for p in pages}
    for d in datas.values():
        d.report = datas
    bar.note("typesetting")
    t0 = time.perf_counter()
    info = {
        "version": __version__, "commit": git_describe(), "quick": quick,
        "date": date.strftime("%Y-%m-%d %H:%M:%S UTC"), "date_obj": date,
        "date_source": "SOURCE_DATE_EPOCH" if from_sde else "time of the run",
        "versions": _versions(),
    }
    out_dir = out.resolve().parent
    work = Path(tempfile.mkdtemp(prefix=".tiltalloc-report-", dir=out_dir))
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out_dir)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        figs = {}
        for p in pages:
            svg = results.get("figure:" + p.key)
            if svg:
                (work / f"{p.key}.svg").write_bytes(svg)
                figs[p.key] = f"{p.key}.svg"
        source, sections = _document(info, pages, datas, figs)
        shutil.copyfile(TS.TEMPLATE, work / "report.typ")
        (work / "main.typ").write_text(source, encoding="utf-8")
        from .figures import font_paths

        pdf = TS.compile_pdf(work / "main.typ", date, font_paths())
        tmp.write_bytes(pdf)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private; give it a normal mode
        if png_dir is not None:
            png = Path(png_dir)
            png.mkdir(parents=True, exist_ok=True)
            imgs = TS.compile_pdf(work / "main.typ", date, font_paths(), format="png",
                                  ppi=110)
            for i, b in enumerate(imgs if isinstance(imgs, list) else [imgs]):
                (png / f"page-{i + 1:02d}.png").write_bytes(b)
        if source_dir is not None:
            shutil.copytree(work, source_dir, dirs_exist_ok=True)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    bar.step("typeset")
    times["typeset"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start
    times.update({f"busy_{k}": v for k, v in busy.items()})
    n_sheets = count_pdf_pages(out)
    say(f"wrote {out} ({n_sheets} pages) in {times['total']:.1f} s")

    outcomes = {}
    analyses = {}
    tables: dict[str, Any] = {}
    facts: list[str] = []
    for p in pages:
        d = datas[p.key]
        e = p.params.get("experiment")
        if p.section == "experiments" and e is not None:
            outcomes[e.key] = d.outcomes()
        if p.section == "analysis" and "job" in p.params:
            analyses[p.title] = d.jobs[p.params["job"]]
        for k, v in d.tables.items():
            if k == "findings":
                facts = v
            else:
                tables[k] = v
    titles = [p.title if not (p.section == "analysis" and not analyses.get(p.title, {})
                              .get("ok", True)) else p.title + " (failed)" for p in pages]
    return ReportInfo(out, titles, quick, from_sde, outcomes, analyses, facts, times, tables,
                      sections, n_sheets)


def report(out: str | Path = "tiltalloc-report.pdf", quick: bool = False,
           progress: bool = False, log: Callable[[str], None] | None = None) -> ReportInfo:
    """Write the PDF report on the built-in scenarios (the API form of ``tiltalloc report``)."""
    return build_report(out, quick=quick, progress=progress, log=log)


if __name__ == "__main__":  # pragma: no cover
    build_report(sys.argv[1] if len(sys.argv) > 1 else "tiltalloc-report.pdf", log=print)

