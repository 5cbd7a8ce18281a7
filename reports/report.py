"""The PDF report: the paper's experiments beside the other allocators, tables, analyses.

:func:`build_report` runs everything on the built-in scenarios (no other input) and writes
one PDF.  Layout (the page titles are returned, and the tests check them):

1. what was run: version, git commit, date, the runs, every parameter of every scenario;
2. the paper's experiments, one page each, a row per paper figure and a column per
   allocator (``pinv`` = the paper, then ``qp``, ``nullspace``, ``gait``): FL3 over 10 s
   (Fig. 7-10) and over the long run (Fig. 12-15), the gait plan (Fig. 20-23), FL4 over
   10 s and over the long run with clipped and clamped propellers (Fig. 24-25);
3. the comparison table of each experiment (:mod:`analysis.metrics`);
4. the analysis pages (linear poles and margins, saturation: describing function and
   region of attraction, drift predicted against simulated); an analysis that raises gives
   a page saying so and why;
5. findings: sentences generated from the measured numbers (:mod:`reports.findings`).

Determinism: with ``SOURCE_DATE_EPOCH`` set, the PDF's dates come from it and the
wall-clock numbers (allocation time per call, steps per second, run times) are left out of
the PDF -- they are printed on the terminal only -- so two runs give byte-identical files.
Without it the date is the current time and the timings are in the tables.

The PDF is written to a temporary file beside the target and moved into place with
:func:`os.replace` when complete: an interrupted or failed run leaves no PDF at the target.
"""

from __future__ import annotations

import datetime as _dt
import importlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltalloc.analysis import metrics as M
from tiltalloc.analysis.compare import RunOutcome, RunSpec, run_many

from . import figures as F
from .findings import findings

__all__ = ["Experiment", "ReportInfo", "build_report", "plan", "analysis_plan",
           "count_pdf_pages", "source_date", "git_describe", "REPORT_ALLOCATORS"]

#: the columns of the experiment pages, for the FL3/FL4 loops and for the gait loop
REPORT_ALLOCATORS = {"fl3": ("pinv", "qp", "nullspace", "gait"), "gait": ("pinv", "qp"),
                     "fl4": ("pinv", "qp", "nullspace", "gait")}
PLOT_ROWS = 6000  # rows kept per run for plotting


@dataclass
class Experiment:
    """One experiment page: a scenario, a duration, the columns and the paper's figures."""

    key: str
    title: str
    scenario: str
    duration: float
    columns: list[tuple[str, str, dict]]        # (label, allocator, overrides)
    rows: list[tuple[str, str]]                 # (panel, paper figure)
    window: tuple[float, float] | None = None
    note: str = ""

    def specs(self, timing_samples: int, keep: int = PLOT_ROWS) -> list[RunSpec]:
        return [RunSpec(self.scenario, alloc, self.duration, overrides=ov or None,
                        label=label, keep=keep, timing_samples=timing_samples)
                for label, alloc, ov in self.columns]


@dataclass
class ReportInfo:
    """What :func:`build_report` did: the file, its pages and the measured numbers."""

    path: Path
    pages: list[str]
    quick: bool
    deterministic: bool
    outcomes: dict[str, list[RunOutcome]]
    analyses: dict[str, dict[str, Any]]
    findings: list[str]
    times: dict[str, float] = field(default_factory=dict)


def _available(loop: str, names) -> list[str]:
    from tiltalloc.alloc.allocators import available_allocators

    have = set(available_allocators(loop))
    return [n for n in names if n in have]


def plan(quick: bool = False) -> list[Experiment]:
    """The experiments of the report (``quick``: shorter long runs, same pages)."""
    long3 = 300.0 if quick else 2000.0
    long4 = 1000.0 if quick else 6000.0
    f3 = [(a, a, {}) for a in _available("fl3", REPORT_ALLOCATORS["fl3"])]
    fg = [(a, a, {}) for a in _available("gait", REPORT_ALLOCATORS["gait"])]
    f4 = [(a, a, {}) for a in _available("fl4", REPORT_ALLOCATORS["fl4"])]
    f4_long = list(f4)
    if any(a == "pinv" for _, a, _ in f4):
        f4_long.insert(1, ("pinv, clamp", "pinv", {"plant.saturation": "clamp"}))
    return [
        Experiment("fl3-10", "FL3 over 10 s (paper Fig. 7-10)", "fl3", 10.0, f3,
                   [("trajectory", "Fig. 7"), ("error", "Fig. 8"), ("inputs", "Fig. 9"),
                    ("direction", "Fig. 10")]),
        Experiment("fl3-long", f"FL3 over {long3:g} s (paper Fig. 12-15: 2000 s)", "fl3",
                   long3, f3, [("trajectory", "Fig. 12"), ("error", "Fig. 13"),
                               ("inputs", "Fig. 14"), ("direction", "Fig. 15")],
                   window=(long3 - 10.0, long3)),
        Experiment("gait-10", "Gait plan over 10 s (paper Fig. 20-23)", "gait", 10.0, fg,
                   [("trajectory", "Fig. 20"), ("error", "Fig. 21"), ("inputs", "Fig. 22"),
                    ("direction", "Fig. 23")],
                   note="nullspace and gait scheduling do not apply to this loop (alpha is "
                        "prescribed): pinv is the paper's static inversion, clipped in the "
                        "plant; qp solves the bounded problem (q >= omega_min^2)."),
        Experiment("fl4-10", "FL4 over 10 s", "fl4", 10.0, f4,
                   [("trajectory", ""), ("error", "Fig. 24"), ("inputs", "Fig. 25"),
                    ("direction", "")]),
        Experiment("fl4-long", f"FL4 over {long4:g} s (paper Fig. 24-25)", "fl4", long4,
                   f4_long, [("error", "Fig. 24"), ("inputs", "Fig. 25"), ("split", "")],
                   note="plant.saturation = clip (the default: the thrust uses max(omega, 0), "
                        "the controller does not know) except 'pinv, clamp' (a limited "
                        "integrator: omega stops at 0)."),
    ]


def analysis_plan(quick: bool = False) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(page title, module, function, keyword arguments) of each analysis page."""
    n_sat = 24 if quick else 200
    t_end = 300.0 if quick else 2000.0
    return [
        ("Linear analysis: FL3 poles and margins", "tiltalloc.analysis.linear", "linear_analysis",
         {"scenario": "fl3"}),
        ("Linear analysis: gait plan poles and margins", "tiltalloc.analysis.linear",
         "linear_analysis",
         {"scenario": "gait"}),
        ("Linear analysis: FL4 poles and margins", "tiltalloc.analysis.linear", "linear_analysis",
         {"scenario": "fl4"}),
        (f"Saturation: gait plan, describing function and region of attraction "
         f"({n_sat} initial errors)", "tiltalloc.analysis.saturation", "saturation_analysis",
         {"scenario": "gait", "n_samples": n_sat, "seed": 0}),
        (f"State drift: FL3 + pinv, predicted against simulated (100-{t_end:g} s)",
         "tiltalloc.analysis.drift", "drift_analysis",
         {"scenario": "fl3", "allocator": "pinv", "t_start": 100.0, "t_end": t_end}),
    ]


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


def _versions() -> str:
    out = [f"Python {platform.python_version()}"]
    for mod in ("numpy", "scipy", "numba", "matplotlib", "control"):
        try:
            out.append(f"{mod} {importlib.import_module(mod).__version__}")
        except Exception:  # noqa: BLE001
            out.append(f"{mod} missing")
    return ", ".join(out)


def count_pdf_pages(path: str | Path) -> int:
    """Number of pages of a PDF, from its ``/Type /Page`` objects (no PDF library needed)."""
    import re

    return len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", Path(path).read_bytes()))


# --- pages --------------------------------------------------------------------------------

def _title_page(info: dict[str, Any], experiments: list[Experiment], analyses):
    from tiltalloc.alloc import load_scenario
    from tiltalloc.alloc.scenario import SCENARIO_KEYS

    fig = F.new_page("tiltalloc report: control allocation in FL loops of the tilt vehicle",
                     "Shen & Tsuchiya, State Drift and Gait Plan in Feedback Linearization "
                     "Control of a Tilt Vehicle - reproduced and compared")
    lines = [
        ("What was run", [
            f"tiltalloc {info['version']}, git commit {info['commit']}",
            f"date {info['date']} ({info['date_source']})",
            f"mode: {'quick (CI)' if info['quick'] else 'full'};  {info['versions']}",
            info["timing_note"],
        ]),
        ("Runs (ode3, dt from each scenario; every run on the built-in scenario)", [
            f"{e.key:9s} {e.scenario:4s} {e.duration:6g} s: "
            + ", ".join(lbl + (f" [{', '.join(f'{k}={v}' for k, v in ov.items())}]" if ov
                              else "") for lbl, _, ov in e.columns)
            for e in experiments]),
        ("Analyses", [f"{fn}({', '.join(f'{k}={v!r}' for k, v in kw.items())})"
                      for _, _, fn, kw in analyses]),
        ("Verdict thresholds (analysis.metrics)", [
            ", ".join(f"{k} = {v:g}" for k, v in M.thresholds().items())]),
    ]
    y = 0.90
    for head, body in lines:
        fig.text(0.02, y, head, fontsize=9, fontweight="bold", va="top")
        y -= 0.028
        import textwrap

        for ln in body:
            for w in textwrap.wrap(ln, 92, subsequent_indent="    ") or [""]:
                fig.text(0.03, y, w, fontsize=6.8, va="top", family="monospace")
                y -= 0.021
        y -= 0.012
    # every parameter of every scenario
    names = ("fl3", "gait", "fl4")
    scs = [load_scenario(n) for n in names]
    flat = [sc.flat() for sc in scs]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.10g}"
        if isinstance(v, list):
            return ", ".join(f"{x:g}" for x in v)
        return str(v)

    body = [[k] + [fmt(f[k]) for f in flat] for k in SCENARIO_KEYS]
    ax = fig.add_axes((0.60, 0.03, 0.39, 0.88))
    ax.set_axis_off()
    ax.set_title("Every parameter (built-in scenarios)", fontsize=9, fontweight="bold",
                 loc="left")
    tab = ax.table(cellText=body, colLabels=["key", *names], loc="upper left",
                   cellLoc="left", colWidths=[0.40, 0.2, 0.2, 0.2])
    tab.auto_set_font_size(False)
    tab.set_fontsize(6.2)
    tab.scale(1.0, 0.78)
    for (r, _), cell in tab.get_celld().items():
        cell.set_linewidth(0.3)
        cell.set_edgecolor("0.7")
        if r == 0:
            cell.set_facecolor("#e8eef7")
            cell.set_text_props(fontweight="bold")
    return fig


def _table_page(exp: Experiment, outs: list[RunOutcome], timings: bool):
    rows = [o.metrics for o in outs]
    groups, heads, cells = M.table_cells(rows, timings=timings)
    notes = [f"{r.allocator}: {r.verdict} - {r.reason}" for r in rows]
    notes.append("")
    notes.append(f"RMS tail = RMS of the position error over t >= "
                 f"{M._tail_start(exp.duration):g} s; split = angle of the net thrust from "
                 "the mid line (0: equal thrusts, +-theta: one propeller); at limit = time "
                 "with a propeller at omega_min / omega_max or an allocation bound; effort = "
                 "time mean of omega1^2 + omega2^2.")
    if timings:
        notes.append(f"alloc med / worst: the allocator's Python allocate() timed on "
                     f"{outs[0].spec.timing_samples} states sampled from the run (fastest of "
                     f"{M.TIMING_REPEATS} calls each; includes the Python call overhead); "
                     "speed: simulated steps per second of wall time, in a worker process.")
    else:
        notes.append("Wall-clock columns (allocation time per call, steps per second) are "
                     "left out: SOURCE_DATE_EPOCH is set, so this PDF is reproducible; the "
                     "terminal printed them.")
    if exp.note:
        notes.append(exp.note)
    return F.table_page(f"Comparison: {exp.title}",
                        f"scenario {exp.scenario}, {exp.duration:g} s; verdict rules in "
                        "analysis.metrics (README: how to read the verdicts)",
                        groups, heads, [r.allocator for r in rows], cells, notes)


def _experiment_page(exp: Experiment, outs: list[RunOutcome]):
    cols = [(o.metrics.allocator, o.result) for o in outs]
    verdicts = {o.metrics.allocator: o.metrics.verdict for o in outs}
    sub = (f"scenario {exp.scenario}, {exp.duration:g} s, columns: "
           + ", ".join(c[0] for c in cols) + " (pinv is the paper's allocation); verdicts "
           "from the comparison table")
    return F.experiment_page(exp.title, sub, cols, exp.rows, exp.window, verdicts,
                             note=exp.note)


def _run_analysis(module: str, func: str, kwargs: dict) -> dict[str, Any]:
    """Call one analysis; return its dict and figure, or the error (never raise)."""
    try:
        mod = importlib.import_module(module)
        res = getattr(mod, func)(**kwargs)
        fig = res.plot()
        try:
            data = res.to_dict()
        except Exception as exc:  # noqa: BLE001
            data = {"to_dict_error": f"{type(exc).__name__}: {exc}"}
        return {"ok": True, "figure": fig, "data": data}
    except Exception as exc:  # noqa: BLE001 - a failed analysis is a page, not a crash
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}


def _save(pdf, fig, title: str, pages: list[str], png_dir: Path | None = None) -> None:
    pdf.savefig(fig)
    pages.append(title)
    if png_dir is not None:
        fig.savefig(png_dir / f"page-{len(pages):02d}.png", dpi=110)
    try:  # figures from pyplot (the analysis plots) must be released
        import matplotlib.pyplot as plt

        plt.close(fig)
    except Exception:  # noqa: BLE001
        pass


# --- the report ---------------------------------------------------------------------------

def build_report(out: str | Path = "tiltalloc-report.pdf", quick: bool = False,
                 progress: bool = False, workers: int | None = None,
                 log: Callable[[str], None] | None = None,
                 png_dir: str | Path | None = None) -> ReportInfo:
    """Run the experiments and analyses and write the PDF report.

    Parameters
    ----------
    out : str or Path
        Target path; written atomically (temporary file in the same directory, then
        :func:`os.replace`).
    quick : bool
        Shorter long runs and fewer saturation samples (same pages), for CI.
    progress : bool
        A progress bar over the runs.
    workers : int, optional
        Worker processes for the runs (default one per core).
    log : callable, optional
        Receives one line per phase (the CLI prints them).
    png_dir : str or Path, optional
        Also save every page as ``page-NN.png`` there (for documentation).

    Returns
    -------
    ReportInfo
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_pdf import PdfPages

    from tiltalloc.alloc import __version__

    say = log or (lambda s: None)
    out = Path(out)
    if not out.resolve().parent.is_dir() or out.is_dir():
        from tiltalloc.alloc.errors import ConfigError

        raise ConfigError(f"cannot write {out}: "
                          + ("it is a directory" if out.is_dir() else
                             f"directory {out.resolve().parent} does not exist"))
    date, from_sde = source_date()
    timings = not from_sde
    times: dict[str, float] = {}
    t_start = time.perf_counter()

    experiments = plan(quick)
    aplan = analysis_plan(quick)
    timing_samples = 50 if quick else M.TIMING_SAMPLES
    keep = PLOT_ROWS // 3 if quick else PLOT_ROWS
    specs = [s for e in experiments for s in e.specs(timing_samples, keep)]
    analyses: dict[str, dict[str, Any]] = {}

    def do_analyses():
        t0 = time.perf_counter()
        for title, mod, fn, kw in aplan:
            with F.report_style():
                analyses[title] = _run_analysis(mod, fn, kw)
        times["analyses"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    outs = run_many(specs, workers=workers, progress=progress, desc="report runs",
                    meanwhile=do_analyses)
    times["runs_and_analyses"] = time.perf_counter() - t0
    by_exp: dict[str, list[RunOutcome]] = {}
    k = 0
    for e in experiments:
        by_exp[e.key] = outs[k:k + len(e.columns)]
        k += len(e.columns)
    say(f"ran {len(specs)} simulations and {len(aplan)} analyses in "
        f"{times['runs_and_analyses']:.1f} s (analyses {times.get('analyses', 0):.1f} s)")
    for e in experiments:
        for o in by_exp[e.key]:
            m = o.metrics
            say(f"  {e.key:9s} {m.allocator:12s} {m.verdict:9s} "
                + (f"{m.steps_per_second / 1e6:5.2f} M steps/s, allocate() median "
                   f"{m.alloc_median_us:.2g} us, worst {m.alloc_worst_us:.2g} us"
                   if not m.error else m.error))

    facts = findings({e.key: [o.metrics for o in by_exp[e.key]] for e in experiments},
                     {t: a.get("data") if a["ok"] else None for t, a in analyses.items()},
                     {e.key: e for e in experiments})

    info = {
        "version": __version__, "commit": git_describe(), "quick": quick,
        "date": date.strftime("%Y-%m-%d %H:%M:%S UTC"),
        "date_source": "SOURCE_DATE_EPOCH" if from_sde else "time of the run",
        "versions": _versions(),
        "timing_note": ("timings are left out of this PDF (SOURCE_DATE_EPOCH set: "
                        "reproducible build); the terminal printed them" if not timings else
                        "wall-clock numbers (timing columns) vary run to run; set "
                        "SOURCE_DATE_EPOCH for a byte-reproducible PDF without them"),
    }
    pages: list[str] = []
    png = Path(png_dir) if png_dir is not None else None
    if png is not None:
        png.mkdir(parents=True, exist_ok=True)
    out_dir = out.resolve().parent
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out_dir)
    os.close(fd)
    tmp = Path(tmp_name)
    t0 = time.perf_counter()
    try:
        meta = {"Title": "tiltalloc report", "Author": "tiltalloc",
                "Subject": "Control allocation in FL loops of a tilt vehicle",
                "Creator": f"tiltalloc {__version__}", "CreationDate": date,
                "ModDate": date}
        with F.report_style(), PdfPages(tmp, metadata=meta) as pdf:
            _save(pdf, _title_page(info, experiments, aplan), "What was run", pages, png)
            for e in experiments:
                _save(pdf, _experiment_page(e, by_exp[e.key]), e.title, pages, png)
            for e in experiments:
                _save(pdf, _table_page(e, by_exp[e.key], timings), f"Comparison: {e.title}",
                      pages, png)
            for title, mod, fn, _ in aplan:
                a = analyses[title]
                if a["ok"]:
                    fig = F.frame_figure(a["figure"], title)
                    _save(pdf, fig, title, pages, png)
                else:
                    _save(pdf, F.failure_page(title, f"{mod}.{fn} raised:", a["error"]),
                          title + " (failed)", pages, png)
            _save(pdf, F.text_page("Findings (generated from the measured numbers)",
                                   [("", [f"- {s}" for s in facts])], width=150),
                  "Findings", pages, png)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private; give it a normal mode
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    times["pdf"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start
    say(f"wrote {out} ({len(pages)} pages) in {times['total']:.1f} s "
        f"(PDF pages {times['pdf']:.1f} s)")
    return ReportInfo(out, pages, quick, from_sde, by_exp, analyses, facts, times)


if __name__ == "__main__":  # pragma: no cover
    build_report(sys.argv[1] if len(sys.argv) > 1 else "tiltalloc-report.pdf",
                 log=print)


def report(out: str | Path = "tiltalloc-report.pdf", quick: bool = False,
           progress: bool = False, log: Callable[[str], None] | None = None) -> ReportInfo:
    """Write the PDF report on the built-in scenarios (the API form of ``tiltalloc report``)."""
    return build_report(out, quick=quick, progress=progress, log=log)
