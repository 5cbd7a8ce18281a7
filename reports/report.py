"""The PDF report: the paper's experiments beside the other allocators, tables, analyses.

:func:`build_report` runs everything on the built-in scenarios (no other input) and writes
one PDF, typeset by Typst.  What it holds is data (:mod:`reports.pages`): numbered sections
-- methods, experiments, comparison, analysis, sweeps (once registered), speed, findings --
each with its pages; the outline becomes the PDF's bookmarks.  Every page is A4 (landscape
where a page's figure needs it).

How it runs: :mod:`tiltalloc.reports.tasks` does every distinct run, analysis and figure of
the pages once, on the engine's worker processes; then this module writes the Typst source
and this process compiles it.  One progress bar covers all of it.

Determinism: with ``SOURCE_DATE_EPOCH`` set the PDF's dates come from it and the speed page
holds no measurement, so two builds give byte-identical files.  The PDF is written to a
temporary file beside the target and moved into place with :func:`os.replace` when complete:
an interrupted or failed run leaves no PDF at the target.
"""

from __future__ import annotations

import datetime as _dt
import importlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pypdf
from tqdm import tqdm

from tiltalloc.alloc import __version__
from tiltalloc.alloc.engine import default_workers
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.analysis.compare import RunOutcome

from . import typeset as TS
from .analysis3d import analysis3d_pages  # noqa: F401 - registers the 3-D analysis pages
from .dates import source_date
from .figures import font_paths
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
from .scenario_table import scenario_table
from .tasks import Task, execute, execute_run, page_data, run_key, tasks_of
from .vehicle3d import vehicle3d_pages  # noqa: F401 - registers the 3-D vehicle's pages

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
                v = version(mod)
            out.append(f"{mod} {v}")
        except Exception:  # noqa: BLE001
            out.append(f"{mod} missing")
    return out


def count_pdf_pages(path: str | Path) -> int:
    """Number of sheets of a PDF (pypdf)."""
    return len(pypdf.PdfReader(str(path)).pages)


# --- the document -------------------------------------------------------------------------

def _date_markup(d: _dt.datetime) -> str:
    return (f"datetime(year: {d.year}, month: {d.month}, day: {d.day}, hour: {d.hour}, "
            f"minute: {d.minute}, second: {d.second})")


def _title_page(info: dict[str, Any], pages: list[Page]) -> str:
    T = TS
    runs = {}
    for p in pages:
        for label, spec in p.runs:
            runs.setdefault(run_key(spec), (p, label, spec))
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
        # a report of some pages only (the tests' 3-D section) has no Table 1 to refer to
        + "\n*Scenario set* (the built-in scenarios; their parameters in #context if "
        "query(<scenarios>).len() > 0 { ref(<scenarios>) } else [`tiltalloc scenarios`]):\n"
        + T.bullets(scen_lines, raw=True)
        # the provenance table above is not one of the report's numbered tables
        + "\n#counter(figure.where(kind: table)).update(0)"
        + "\n#pagebreak()\n#outline(depth: 2, indent: auto)\n")


def _page_markup(page: Page, data: PageData, fig_path: str | None, first_in: Any) -> str:
    parts = []
    if first_in is not None:
        parts.append(TS.heading(first_in.title, 1))
        if first_in.intro:  # sticky: never left alone at the foot of a sheet
            parts.append(f"\n#block(sticky: true)[{first_in.intro}]\n")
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
    if page.new_sheet or (first_in is not None and first_in.new_page):
        return f"\n#pagebreak(weak: true)\n{inner}\n"
    if first_in is not None:
        return f"\n#v(2em)\n{inner}\n"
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
            src.append("\n#landscape[" + TS.heading("Scenario parameters", 2)
                       + scenario_table() + "]\n")
    return "".join(src), sections


# --- progress -----------------------------------------------------------------------------

class _Progress:
    """One bar on stderr over every task and the typesetting (only on a terminal)."""

    def __init__(self, enabled: bool):
        self.bar = None
        if enabled:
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
    if not out.resolve().parent.is_dir() or out.is_dir():
        raise ConfigError(f"cannot write {out}: "
                          + ("it is a directory" if out.is_dir() else
                             f"directory {out.resolve().parent} does not exist"))
    date, from_sde = source_date()
    cfg = ReportConfig(quick=quick, deterministic=from_sde)
    pages = collect_pages(cfg)
    tasks = tasks_of(pages)
    bar.total(len(tasks) + 1)
    times: dict[str, float] = {"plan": time.perf_counter() - t_start}
    busy: dict[str, float] = {"run": 0.0, "job": 0.0, "figure": 0.0}

    def done(t: Task) -> None:
        busy[t.kind] += t.seconds  # time inside the tasks, summed over the workers
        times[f"done_{t.kind}"] = time.perf_counter() - t_start  # last one finished at
        bar.step(t.label)

    n = default_workers(len(tasks)) if workers is None else max(1, int(workers))
    t0 = time.perf_counter()
    results = execute(tasks, cfg, n, done, times)
    times["work"] = time.perf_counter() - t0

    datas = {p.key: page_data(p, cfg, results) for p in pages}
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

