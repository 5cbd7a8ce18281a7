"""What the report holds: sections, and the pages registered in them.

The report is data: a list of :class:`Section` and the pages that the functions registered
with :func:`register_pages` return.  :mod:`tiltalloc.reports.report` collects every page's runs and
jobs, does each distinct one once (a run shared by two pages -- an experiment's figure and
its comparison table -- is simulated once), draws the figures in worker processes and
typesets the pages in section order.  A section without pages is left out.

Adding a page is one function::

    from tiltalloc.reports.pages import Page, register_pages, experiment_runs

    @register_pages
    def fl3_fault_pages(cfg):
        runs = experiment_runs("fl3-fault", 60.0, ("pinv", "qp", "nullspace"))
        return [Page("fl3-fault", "experiments", "FL3 with a propeller fault over 60 s",
                     runs=runs, figure=experiment_figure_job,
                     params={"rows": [("error", ""), ("thrust", ""), ("direction", "")]})]

``figure`` (drawn in a worker process; it must be a module-level function) and ``body``
(Typst markup, in this process) receive a :class:`PageData` with the page's finished runs
and jobs.  A job is any module-level function of keyword arguments whose result pickles --
a sweep, a measurement -- declared with :class:`Job`; :func:`analysis_job` wraps an
analysis that has ``.to_dict()`` and ``.plot()``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from tiltalloc.alloc.allocators import available_allocators, describe_allocators
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis.compare import RunOutcome, RunSpec
from tiltalloc.analysis.speed import measure_speed

from . import typeset as T
from .analysis_text import analysis_markup
from .figures import PANELS, analysis_svg, experiment_figure, report_style
from .findings import findings, symbols

__all__ = ["Section", "SECTIONS", "Page", "PageData", "Job", "ReportConfig", "register_pages",
           "PAGE_FACTORIES", "collect_pages", "experiment_runs", "analysis_job",
           "run_analysis", "experiment_figure_job", "Experiment", "plan", "analysis_plan",
           "REPORT_ALLOCATORS", "PLOT_ROWS", "comparison_columns"]

#: the columns of the experiment pages, for the FL3/FL4 loops and for the gait loop
REPORT_ALLOCATORS = {"fl3": ("pinv", "qp", "nullspace", "gait"), "gait": ("pinv", "qp"),
                     "fl4": ("pinv", "qp", "nullspace", "gait")}
PLOT_ROWS = 6000  # rows kept per run for plotting


# --- the data model -----------------------------------------------------------------------

@dataclass(frozen=True)
class Section:
    """A numbered section of the report (an outline entry and a PDF bookmark)."""

    key: str
    title: str
    intro: str = ""   # Typst markup under the heading
    new_page: bool = True  # False: follows the section before on its sheet (no half-empty page)


#: the report's sections, in order; pages name theirs by key
SECTIONS: list[Section] = [
    Section("methods", "Methods",
            "What each allocator and each saturation model does, and how the verdicts of the "
            "comparison tables are decided."),
    Section("experiments", "Experiments",
            "The paper's experiments on the built-in scenarios, one page each: a column per "
            "allocator (`pinv` is the paper's allocation), a row per figure of the paper."),
    Section("comparison", "Comparison",
            "The numbers of every run of the experiments, one table per experiment, each run's "
            "verdict with the numbers that decided it under the table. No wall-clock figures: "
            "speed has its own section. RMS tail: RMS of the position error over the tail "
            "(under each table). Split: angle of the net thrust from the mid line (0: equal "
            "thrusts, ±θ: one propeller). At limit: time with a propeller at ω#sub[min] or "
            "ω#sub[max] or an allocation bound. Effort: time mean of ω₁² + ω₂². Verdict rules: "
            "section Methods."),
    Section("analysis", "Analysis",
            "Linearisation about the orbit, stability under saturation and the state-drift "
            "theory, each checked against simulations.", new_page=False),
    Section("sweeps", "Sweeps", "Studies over many runs.", new_page=False),
    Section("speed", "Speed", "", new_page=False),
    Section("findings", "Findings",
            "Sentences generated from the measured numbers: with other numbers the same "
            "code says other things.", new_page=False),
]


@dataclass(frozen=True)
class Job:
    """A unit of work for a worker process: ``func(**kwargs)``, done once per report.

    ``func`` must be importable by name (a module-level function), its result picklable.
    Two pages declaring equal jobs share one result.  ``cost`` orders the work (largest
    first) so that the pool finishes together.
    """

    label: str
    func: Callable[..., Any]
    kwargs: tuple[tuple[str, Any], ...] = ()
    cost: float = 1.0

    @property
    def key(self) -> str:
        return f"{self.func.__module__}.{self.func.__qualname__}({self.kwargs!r})"

    def call(self) -> Any:
        return self.func(**dict(self.kwargs))


@dataclass
class ReportConfig:
    """What every page factory may read: quick or full, deterministic or not."""

    quick: bool = False
    deterministic: bool = False


@dataclass
class Page:
    """One page of the report.

    Parameters
    ----------
    key : str
        Unique; names the figure file.
    section : str
        Key of a :data:`SECTIONS` entry.
    title : str
        The page's heading (and its bookmark).
    runs : sequence of (column label, RunSpec)
        Simulations the page shows.
    jobs : sequence of Job
        Other work (analyses, sweeps, measurements).
    figure : callable, optional
        ``figure(data) -> Figure or SVG bytes``, run in a worker process.
    caption : str or callable
        Typst markup under the figure (or ``caption(data)``).
    body : callable, optional
        ``body(data) -> str``: Typst markup after the figure (tables, notes).
    landscape : bool
        A4 landscape (figures with many columns) instead of portrait.
    params : dict
        Free parameters for ``figure`` and ``body`` (e.g. the panel rows).
    new_sheet : bool
        Start on a new sheet (portrait pages; ``False`` lets short pages such as tables
        follow each other on one sheet).  A section's first page always starts one.
    """

    key: str
    section: str
    title: str
    runs: Sequence[tuple[str, RunSpec]] = ()
    jobs: Sequence[Job] = ()
    figure: Callable[[PageData], Any] | None = None
    caption: str | Callable[[PageData], str] = ""
    body: Callable[[PageData], str] | None = None
    landscape: bool = False
    params: dict[str, Any] = field(default_factory=dict)
    new_sheet: bool = True


@dataclass
class PageData:
    """What a page's ``figure`` and ``body`` functions see."""

    page: Page
    config: ReportConfig
    runs: dict[str, RunOutcome]
    jobs: dict[str, Any]
    report: dict[str, PageData] | None = None   # every page's data, for summary pages
    tables: dict[str, Any] = field(default_factory=dict)  # filled by body(): shown numbers

    @property
    def params(self) -> dict[str, Any]:
        return self.page.params

    def outcomes(self) -> list[RunOutcome]:
        return [self.runs[label] for label, _ in self.page.runs]


PAGE_FACTORIES: list[Callable[[ReportConfig], list[Page]]] = []


def register_pages(factory: Callable[[ReportConfig], list[Page]]):
    """Register ``factory(config) -> list of Page``; pages keep registration order within
    their section."""
    PAGE_FACTORIES.append(factory)
    return factory


def collect_pages(config: ReportConfig) -> list[Page]:
    """Every registered page, grouped by section in :data:`SECTIONS` order."""
    pages = [p for f in PAGE_FACTORIES for p in f(config)]
    order = {s.key: i for i, s in enumerate(SECTIONS)}
    for p in pages:
        if p.section not in order:
            raise ValueError(f"page {p.key!r}: unknown section {p.section!r}; sections: "
                             + ", ".join(order))
    keys = [p.key for p in pages]
    dup = {k for k in keys if keys.count(k) > 1}
    if dup:
        raise ValueError(f"duplicate page keys: {', '.join(sorted(dup))}")
    return sorted(pages, key=lambda p: order[p.section])  # stable within a section


# --- helpers for pages --------------------------------------------------------------------

def _available(loop: str, names) -> list[str]:
    have = set(available_allocators(loop))
    return [n for n in names if n in have]


def experiment_runs(scenario: str, duration: float, allocators: Sequence[str],
                    extra: Sequence[tuple[str, str, dict]] = (), keep: int = PLOT_ROWS
                    ) -> list[tuple[str, RunSpec]]:
    """(label, RunSpec) of one scenario with each allocator, plus ``extra`` (label,
    allocator, overrides) columns; no wall-clock timing (the speed page measures that)."""
    cols = [(a, a, {}) for a in allocators] + list(extra)
    return [(label, RunSpec(scenario, alloc, duration, overrides=ov or None, label=label,
                            keep=keep, timing_samples=0)) for label, alloc, ov in cols]


def run_analysis(module: str, function: str, **kwargs) -> dict[str, Any]:
    """Do one analysis in a worker: its ``to_dict()`` and its ``.plot()`` as SVG, or the
    error (never raises: a failed analysis is a page saying so)."""
    try:
        res = getattr(importlib.import_module(module), function)(**kwargs)
    except Exception as exc:  # noqa: BLE001
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                "call": f"{module}.{function}"}
    try:
        data = res.to_dict()
    except Exception as exc:  # noqa: BLE001
        data = {"to_dict_error": f"{type(exc).__name__}: {exc}"}
    try:
        svg = analysis_svg(res)
    except Exception as exc:  # noqa: BLE001
        return {"ok": False, "error": f"plot: {type(exc).__name__}: {exc}", "data": data,
                "call": f"{module}.{function}"}
    try:  # the page's text: the numbers `tiltalloc analyze` prints, in sentences
        markup = analysis_markup(res)
    except Exception as exc:  # noqa: BLE001 - the figure and the data still make a page
        markup = T.paragraph(f"(The text of this page failed: {type(exc).__name__}: {exc})")
    return {"ok": True, "data": data, "svg": svg, "call": f"{module}.{function}",
            "markup": markup}


def analysis_job(label: str, module: str, function: str, cost: float = 1.0,
                 **kwargs) -> Job:
    """A :class:`Job` doing ``module.function(**kwargs)`` through :func:`run_analysis`."""
    return Job(label, run_analysis, (("module", module), ("function", function),
                                     *sorted(kwargs.items())), cost)


def experiment_figure_job(data: PageData):
    """Figure of an experiment page (``params``: ``rows``, ``window``)."""
    cols = []
    marks: list[tuple[float, str]] = []
    for o in data.outcomes():
        m = o.metrics
        cols.append((f"{m.allocator} ({m.verdict})", o.result))
        if m.fault_time is not None and not marks:
            marks.append((m.fault_time, f"fault (t = {m.fault_time:g} s)"))
    with report_style():
        return experiment_figure(cols, data.params["rows"], data.params.get("window"),
                                 marks=marks)


# --- the paper's experiments --------------------------------------------------------------

@dataclass
class Experiment:
    """One experiment: a scenario, a duration, the columns and the paper's figures."""

    key: str
    title: str
    scenario: str
    duration: float
    columns: list[tuple[str, str, dict]]        # (label, allocator, overrides)
    rows: list[tuple[str, str]]                 # (panel, paper figure number or "")
    window: tuple[float, float] | None = None
    note: str = ""
    paper: str = ""                             # the paper's figures this reproduces

    def runs(self, keep: int = PLOT_ROWS) -> list[tuple[str, RunSpec]]:
        return experiment_runs(self.scenario, self.duration, (), self.columns, keep)

    def report_runs(self, cfg: ReportConfig) -> list[tuple[str, RunSpec]]:
        """The runs as the report asks for them: the experiment page and its comparison
        table ask for the same ones, so each is simulated once."""
        return self.runs(PLOT_ROWS // 3 if cfg.quick else PLOT_ROWS)


def plan(quick: bool = False) -> list[Experiment]:
    """The paper's experiments (``quick``: shorter long runs, same pages)."""
    long3 = 300.0 if quick else 2000.0
    long4 = 1000.0 if quick else 6000.0
    f3 = [(a, a, {}) for a in _available("fl3", REPORT_ALLOCATORS["fl3"])]
    fg = [(a, a, {}) for a in _available("gait", REPORT_ALLOCATORS["gait"])]
    f4 = [(a, a, {}) for a in _available("fl4", REPORT_ALLOCATORS["fl4"])]
    f4_long = list(f4)
    if any(a == "pinv" for _, a, _ in f4):
        f4_long.insert(1, ("pinv, clamp", "pinv", {"plant.saturation": "clamp"}))
    dir_rows = [("trajectory", ""), ("error", ""), ("inputs", ""), ("direction", "")]
    return [
        Experiment("fl3-10", "FL3 over 10 s", "fl3", 10.0, f3,
                   [("trajectory", "7"), ("error", "8"), ("inputs", "9"), ("direction", "10")],
                   paper="Fig. 7–10"),
        Experiment("fl3-long", f"FL3 over {long3:g} s", "fl3", long3, f3,
                   [("trajectory", "12"), ("error", "13"), ("inputs", "14"),
                    ("direction", "15")], window=(long3 - 10.0, long3),
                   paper="Fig. 12–15" + ("" if long3 == 2000.0 else " (the paper: 2000 s)")),
        Experiment("gait-10", "Gait plan over 10 s", "gait", 10.0, fg,
                   [("trajectory", "20"), ("error", "21"), ("inputs", "22"),
                    ("direction", "23")], paper="Fig. 20–23",
                   note="`nullspace` and gait scheduling do not apply to this loop (α is "
                        "prescribed): `pinv` is the paper's static inversion, clipped in the "
                        "plant; `qp` solves the bounded problem (q ≥ ω#sub[min]²)."),
        Experiment("fl4-10", "FL4 over 10 s", "fl4", 10.0, f4, dir_rows,
                   note="The paper shows FL4 only over the long run (Fig. 24–25); this page "
                        "is the first 10 s, for comparison with FL3's Fig. 7–10."),
        Experiment("fl4-long", f"FL4 over {long4:g} s", "fl4", long4, f4_long,
                   [("error", "24"), ("thrust", "25"), ("omega", ""), ("split", "")],
                   paper="Fig. 24–25",
                   note="`plant.saturation = clip` (the default: the thrust uses max(ω, 0), "
                        "the controller does not know) except `pinv, clamp` (a limited "
                        "integrator: ω stops at 0). The paper's Fig. 25 plots ω²; here the "
                        "thrust row shows the thrust the plant really gives, "
                        "K#sub[F] max(ω, 0)², beside the controller's ω: after a propeller "
                        "crosses zero its ω² climbs back while its thrust stays zero."
                        + ("" if long4 >= 30000 else " The paper's divergence shows after "
                           "about 3×10⁴ s; the clipped run here diverges sooner or not, "
                           "as its verdict says.")),
        # a real vehicle (the realism keys): a propeller lost, and everything at once
        Experiment("fl3-fault", "FL3 with a lost propeller", "fl3-fault", 70.0,
                   [(a, a, {}) for a in _available("fl3", ("pinv", "qp"))]
                   + [("pinv, never detected", "pinv", {"fault.detection_delay": "inf"})],
                   [("error", ""), ("thrust", ""), ("inputs", ""), ("direction", "")],
                   window=(40.0, 70.0),
                   note="Propeller 2 loses all its thrust at t = 50 s and the controller "
                        "learns of it 0.1 s later: the loop goes on tracking on one thrust "
                        "(ω₁ → 100 rad/s, the tilt turning it to the centre), with `pinv` "
                        "as with `qp`. Never detected, the controller's model keeps the lost "
                        "thrust and the loop loses the circle (verdict `unrecovered`)."),
        Experiment("fl3-real", "FL3 on a real vehicle", "fl3-real", 60.0,
                   [(a, a, {}) for a in _available("fl3", ("pinv", "nullspace", "qp"))],
                   [("trajectory", ""), ("error", ""), ("inputs", ""), ("direction", "")],
                   note="100 Hz control with one sample of delay, motors with τ = 20 ms and "
                        "a 2000 rad/s² rate cap, a 5 % mass error, measurement noise "
                        "(1 cm, 1 cm/s, 1 rad/s, 1 mrad) and a 0.5 N wind: without integral "
                        "action the error settles at a steady offset (verdict `offset`)."),
    ]


def _experiment_caption(e: Experiment) -> Callable[[PageData], str]:
    def cap(data: PageData) -> str:
        what = (f"Reproduces the paper's {e.paper}" if e.paper else "")
        named = [f"{PANELS[r][0]} (Fig. {f})" for r, f in e.rows if f]
        if what and named:
            what += ": rows " + ", ".join(named)
        what += ". " if what else ""
        return (what + f"Scenario `{e.scenario}`, {e.duration:g} s; columns: "
                + ", ".join(f"`{label}`" for label, _, _ in e.columns)
                + (". The direction row shows the mid line φ and φ ± θ measured from the "
                   "direction from the vehicle to the centre (the paper's Fig. 11): tracking "
                   "needs 0 inside φ ± θ; the angle is wrapped, so a line leaving at −π "
                   "comes back at +π (the same direction)" if any(r == "direction"
                                                                 for r, _ in e.rows)
                   else "") + ". Verdicts from the comparison table.")
    return cap


def _note(e: Experiment) -> Callable[[PageData], str]:
    def body(data: PageData) -> str:
        return f"\n#note[{e.note}]\n" if e.note else ""
    return body


@register_pages
def experiment_pages(cfg: ReportConfig) -> list[Page]:
    out = []
    for e in plan(cfg.quick):
        out.append(Page(e.key, "experiments", e.title, runs=e.report_runs(cfg),
                        figure=experiment_figure_job, caption=_experiment_caption(e),
                        body=_note(e), landscape=True,
                        params={"rows": e.rows, "window": e.window, "experiment": e}))
    return out


# --- comparison tables --------------------------------------------------------------------

def comparison_columns() -> list[T.Column]:
    """Columns of the comparison tables: unit in the header, one format per column, the
    digits chosen per quantity."""
    sci2, sci3 = T.fmt_sci(2), T.fmt_sci(3)
    return [
        T.Column("RMS tail", "m", "rms_error", sci2, "tracking"),
        T.Column("max", "m", "max_error", T.fmt_sig(3), "tracking"),
        T.Column("final", "m", "final_error", sci2, "tracking"),
        T.Column("split end", "rad", "final_split", T.fmt_fixed(3, signed=True), "drift"),
        T.Column("split rate", "rad/s", "split_rate", sci2, "drift"),
        T.Column("|ω₁²−ω₂²|", "rad²/s²", "final_dq", sci3, "drift"),
        T.Column("first hit", "s", "first_limit_time", T.fmt_time(2), "limits"),
        T.Column("at limit", "s", "time_at_limit", T.fmt_fixed(2), "limits"),
        T.Column("min ω", "rad/s", "min_omega", T.fmt_fixed(1), "limits"),
        T.Column("mean ω₁²+ω₂²", "rad²/s²", "mean_effort", T.fmt_fixed(0), "effort"),
        T.Column("fallbacks", "", "fallbacks", lambda v: "–" if v is None else str(v),
                 "numerics"),
        T.Column("verdict", "", "verdict", str, "", "left"),
    ]


def _comparison_body(e: Experiment) -> Callable[[PageData], str]:
    def body(data: PageData) -> str:
        rows = []
        for o in data.outcomes():
            d = o.metrics.to_dict()
            d["name"] = o.metrics.allocator
            if o.metrics.error:
                d = {"name": d["name"], "verdict": "failed"}
            rows.append(d)
        cols = comparison_columns()
        src, cells = T.table(cols, rows, first="allocator",
                             caption=f"{T.text(e.title)}: scenario `{e.scenario}`.",
                             font_size="7.5pt")
        data.tables[e.key] = {"columns": [c.key for c in cols], "rows": rows,
                              "cells": cells}
        reasons = [f"*{T.text(o.metrics.allocator)}*: {T.text(o.metrics.verdict)} — "
                   + T.text(symbols(o.metrics.error or o.metrics.reason))
                   for o in data.outcomes()]
        tail = M._tail_start(e.duration)
        return (src + f"#text(size: 8.5pt)[{T.bullets(reasons, raw=True)}]"
                + f"\n#note[RMS tail: over t ≥ {tail:g} s.]\n")
    return body


@register_pages
def comparison_pages(cfg: ReportConfig) -> list[Page]:
    out = []
    for e in plan(cfg.quick):
        out.append(Page(f"{e.key}-table", "comparison", e.title, runs=e.report_runs(cfg),
                        body=_comparison_body(e), params={"experiment": e},
                        new_sheet=False))
    return out


# --- analyses -----------------------------------------------------------------------------

def analysis_plan(quick: bool = False) -> list[tuple[str, str, str, dict[str, Any], str]]:
    """(page title, module, function, keyword arguments, caption) of each analysis page."""
    n_sat = 24 if quick else 200
    # the certificates' verification: 500 sampled starts (the issue's count, and the
    # tests'), 150 in the quick report -- its pages say how many
    n_cert = 150 if quick else 500
    # and the describing function's grid, the directions searched beyond the region
    fast = {"n_certificate": n_cert}
    if quick:
        fast.update(df_points=(75, 500), n_directions=8)
    t_end = 300.0 if quick else 2000.0
    # fewer samples than the certificate's definition: preliminary, never certified/verified
    certified = f"preliminary ({n_cert} samples)" if quick else "certified"
    verified = f"preliminary ({n_cert} samples)" if quick else "verified"
    checked = f"checked (preliminary: {n_cert} samples)" if quick else "verified"
    lin = ("Left: poles in the s-plane [rad/s] -- the designed ones, the same shifted by "
           "± iΩ as they must appear in the frame rotating with the reference, and the "
           "eigenvalues of the real loop linearised on the orbit. Right: sensitivity |S| and "
           "complementary sensitivity |T| of one axis at the virtual input.")
    return [
        ("Linear analysis: FL3 poles and margins", "tiltalloc.analysis.linear",
         "linear_analysis", {"scenario": "fl3"}, lin),
        ("Linear analysis: gait plan poles and margins", "tiltalloc.analysis.linear",
         "linear_analysis", {"scenario": "gait"}, lin),
        ("Linear analysis: FL4 poles and margins", "tiltalloc.analysis.linear",
         "linear_analysis", {"scenario": "fl4"}, lin),
        (f"Saturation: gait plan, describing function and region of attraction "
         f"({n_sat} initial errors)", "tiltalloc.analysis.saturation", "saturation_analysis",
         {"scenario": "gait", "n_samples": n_sat, "seed": 0, **fast},
         f"Left: the {certified} ellipsoid (LMI, generalised sector condition) projected on the "
         "position error, with the sampled initial errors flown in the full loop. Right: each "
         "saturated channel's loop H(jω) and the locus −1/N(A) of its describing function."),
        (f"Saturation: FL3 + nullspace, a {verified} region ({n_sat} initial errors)",
         "tiltalloc.analysis.saturation", "saturation_analysis",
         {"scenario": "fl3", "allocator": "nullspace", "n_samples": n_sat, "seed": 0, **fast},
         f"Left: the region {checked} in the full loop (the larger verified of the "
         "sector-condition LMI ellipsoid of the full linearised loop, split mode included, and "
         "the Lyapunov one, shrunk until every sampled start with q > 0 converges) projected "
         "on the position error, with the sampled initial errors. "
         "Right: each saturated channel's loop H(jω) and the locus −1/N(A)."),
        (f"State drift: FL3 + pinv, predicted against simulated ({100:g}–{t_end:g} s)",
         "tiltalloc.analysis.drift", "drift_analysis",
         {"scenario": "fl3", "allocator": "pinv", "t_start": 100.0, "t_end": t_end},
         "Left: ω² simulated over the whole run and predicted by the reduced flow δ̇ = f(δ) "
         "from t = 100 s on. Right: the drift rate f over the family of relative equilibria."),
    ]


def _analysis_body(job_label: str) -> Callable[[PageData], str]:
    def body(data: PageData) -> str:
        a = data.jobs[job_label]
        if not a["ok"]:
            return ("\n*This analysis failed.* " + T.text(f"{a['call']} raised: {a['error']}")
                    + "\n")
        out = a.get("markup") or ""
        d = a.get("data", {})
        if d.get("times") and d.get("predicted") and d.get("simulated"):
            cols = [T.Column(h, "rad²/s²", k, T.fmt_fixed(2)) for k, h in (
                ("q1p", "ω₁² predicted"), ("q1s", "ω₁² simulated"), ("q2p", "ω₂² predicted"),
                ("q2s", "ω₂² simulated"))]
            cols.append(T.Column("largest rel. error", "", "err", T.fmt_sci(2)))
            pr, sm, rel = d["predicted"], d["simulated"], d.get("rel_error", {})
            rows = []
            for i, t in enumerate(d["times"]):
                errs = [v[i] for v in (rel.get("q1", []), rel.get("q2", []))
                        if i < len(v) and v[i] is not None]
                rows.append({"name": f"{t:g}", "q1p": pr["q1"][i], "q1s": sm["q1"][i],
                             "q2p": pr["q2"][i], "q2s": sm["q2"][i],
                             "err": max(errs) if errs else None})
            ref = d.get("reference") or {}
            what = (f"a converged simulation (ode3 at dt = {ref['dt']:g} s, the scenario's "
                    f"sim.dt / {ref['refine']:g})" if ref else "the simulation's")
            src, _ = T.table(cols, rows, first="t [s]", caption=f"The drift theory's ω² "
                             f"against {what}.", font_size="7pt")
            out += "\n" + src
        return out
    return body


def _analysis_figure(data: PageData):
    a = data.jobs[data.params["job"]]
    return a.get("svg") if a["ok"] else None


@register_pages
def analysis_pages(cfg: ReportConfig) -> list[Page]:
    out = []
    for i, item in enumerate(analysis_plan(cfg.quick)):
        title, mod, fn, kw = item[:4]
        caption = item[4] if len(item) > 4 else ""
        cost = 8.0 if "saturation" in fn else 1.0
        job = analysis_job(title, mod, fn, cost=cost, **kw)
        out.append(Page(f"analysis-{i + 1}", "analysis", title, jobs=[job],
                        figure=_analysis_figure, caption=caption,
                        body=_analysis_body(title), params={"job": title},
                        new_sheet=False))
    return out


# --- sweeps -------------------------------------------------------------------------------

def sweep_plan(quick: bool = False) -> list[tuple]:
    """The report's sweep studies: (title, function of ``tiltalloc.analysis.studies``, cost[,
    keyword arguments])."""
    return list(SWEEP_STUDIES)


SWEEP_STUDIES = (
    ("Gait loop: NNLS against the paper's clipping over random starts",
     "gait_nnls_vs_clipping", 4.0),
    ("FL3: drift rate against the wpinv tilt weight", "drift_vs_tilt_weight", 2.0),
    ("nullspace against pinv under mass and K_F mismatch", "mismatch_study", 2.0),
    ("Gait loop: the empirical region of convergence", "convergence_region", 3.0,
     {"ellipse": "certificate"}),
)


#: captions of the sweep pages (by study function)
SWEEP_CAPTIONS = {
    "gait_nnls_vs_clipping": "Left: the distribution of the ISE ratio qp/pinv over the random "
                             "starts where both converge (log scale; left of the dotted line "
                             "NNLS is better), the paper's start marked. Right: the fraction "
                             "of starts where each diverges.",
    "drift_vs_tilt_weight": "Left: the split's drift rate at the end of the run against the "
                            "wpinv weight on the tilt rate, simulated and from the drift "
                            "theory, for two gain sets. Right: the split angle at the end "
                            "(dotted: the cone's edge ±θ).",
    "mismatch_study": "The split's drift rate at the end of each run (colour, log scale, "
                      "one scale for both allocators) and its verdict, in each cell of the "
                      "plant's mass × K#sub[F] relative to the controller's model.",
    "convergence_region": "Final position error (colour, log scale) of each start on the grid "
                          "of initial position offsets; crosses: starts that do not "
                          "converge; pink: the certified region of the analysis section.",
}


def _study_caption(fn: str, job_label: str) -> Callable[[PageData], str]:
    def cap(data: PageData) -> str:
        text = SWEEP_CAPTIONS.get(fn, "")
        a = data.jobs[job_label]
        frac = (a.get("data") or {}).get("data", {}).get("diverge_fraction") if a["ok"] \
            else None
        if fn == "gait_nnls_vs_clipping" and frac and not any(frac.values()):
            # the figure leaves out its bar chart of 0 % against 0 %: say it here
            text = text.split(" Right:")[0] + " No start diverges with either method."
        return text
    return cap


def _study_body(job_label: str) -> Callable[[PageData], str]:
    def body(data: PageData) -> str:
        a = data.jobs[job_label]
        if not a["ok"]:
            return ("\n*This study failed.* " + T.text(f"{a['call']} raised: {a['error']}")
                    + "\n")
        return "\n" + T.text(symbols(a["data"].get("finding", ""))) + "\n"
    return body


@register_pages
def sweep_pages(cfg: ReportConfig) -> list[Page]:
    """The studies over many runs (``tiltalloc.analysis.studies``), run in this report's workers."""
    out = []
    for i, (title, fn, cost, *kw) in enumerate(sweep_plan(cfg.quick)):
        job = analysis_job(title, "tiltalloc.analysis.studies", fn, cost=cost,
                           quick=cfg.quick, scheduler="inprocess", **(kw[0] if kw else {}))
        out.append(Page(f"sweep-{i + 1}", "sweeps", title, jobs=[job],
                        figure=_analysis_figure, body=_study_body(title),
                        caption=_study_caption(fn, title),
                        params={"job": title}, new_sheet=False))
    return out


# --- methods ------------------------------------------------------------------------------

_ALLOCATOR_PROSE = {
    "pinv": "the paper's allocation: the minimum-norm solution u = Bᵀ(BBᵀ)⁻¹ν; the "
            "propeller limits are ignored.",
    "wpinv": "the weighted minimum-norm solution (weights W#sub[u] from "
             "`allocator.weights`).",
    "nullspace": "`pinv` plus the null-space part $(I - B^+ B) u_\"pref\"$ of the preferred "
                 "input that holds the thrust split: the part `pinv` throws away.",
    "gait": "gait scheduling: the tilt rate is prescribed so that the mid line φ points at "
            "the centre, leaving a square system in ω, kept inside the limits.",
    "rpi": "redistributed pseudo-inverse: inputs that saturate are fixed at their limit and "
           "the rest re-allocated.",
    "qp": "the bounded least-squares problem solved exactly by the project's own active-set "
          "solver, compiled into the simulator and warm-started.",
}


def _methods_body(data: PageData) -> str:
    descs = describe_allocators()
    items = []
    for name in ("pinv", "wpinv", "nullspace", "gait", "rpi", "qp"):
        if name in descs:
            items.append(f"*`{name}`*: {_ALLOCATOR_PROSE[name]}")
    ext = [n for n in descs if n.startswith("qp-")]
    if ext:
        items.append(", ".join(f"`{n}`" for n in ext) + ": the same bounded problem through "
                     "external solvers, run in the Python loop; references for `qp`.")
    th = M.thresholds()
    return (
        "\n=== Allocation\n"
        "Every loop builds one allocation problem and hands it to an allocator: "
        "effectiveness B, virtual command ν, bounds lo ≤ u ≤ hi from the propeller limits "
        "and a preferred input u#sub[pref]. Every method solves (a case of) QCAT's weighted "
        "least squares,\n"
        "$ min_u norm(W_v (B u - nu))^2 + epsilon norm(W_u (u - u_\"pref\"))^2 quad "
        "\"subject to\" quad \"lo\" <= u <= \"hi\". $\n"
        + T.bullets(items, raw=True)
        + "\n=== Saturation models of the plant\n"
        "How ω ≥ 0 is modelled decides what happens once a propeller reaches zero "
        "(`plant.saturation`):\n"
        + T.bullets([
            "*`none`*: ω may go negative; the thrust stays K#sub[F]ω², so the limit is "
            "simply ignored.",
            "*`clamp`*: a limited integrator: ω stops at 0 and the controller sees the true "
            "ω.",
            "*`clip`*: the thrust uses max(ω, 0) while the integrator and the controller keep "
            "the unclipped ω -- a saturation the controller does not know about. Under this "
            "model the paper's FL4 divergence (Fig. 24) appears. The default of every "
            "scenario."], raw=True)
        + "\n=== Verdicts\n"
        f"Each run gets the first verdict whose rule matches. The transient is the first "
        f"{th['TRANSIENT_TIME']:g} s, or the first {100 * th['TRANSIENT_FRACTION']:g} % of a "
        "shorter run; the tail is the rest.\n"
        + T.bullets([
            f"*diverges*: the run stopped (singular or non-finite), or the final error is "
            f"above {th['DIVERGE_ERROR']:g} m and growing (the mean error over the second "
            f"half of the tail exceeds {1 + th.get('OFFSET_TOLERANCE', 0.1):g} times that "
            f"over the first half), or it grew past {th['GROWTH_FACTOR']:g} times its "
            f"smallest value in the tail (and above {1000 * th['GROWTH_FLOOR']:g} mm).",
            *([f"*unrecovered*: after a propeller fault (`fault.time`) the error never came "
               f"back below {th['RECOVERY_ERROR']:g} m (or twice the error at the fault) to "
               "stay."] if "RECOVERY_ERROR" in th else []),
            *([f"*offset*: the final error is above {th['DIVERGE_ERROR']:g} m but steady, "
               "neither growing nor coming down: a bounded tracking error (a mass error, "
               "wind) that the loop, without integral action, does not remove."]
              if "OFFSET_TOLERANCE" in th else []),
            f"*saturates*: a propeller spent at least {100 * th['SATURATE_FRACTION']:g} % of "
            "the run at a limit (ω#sub[min], ω#sub[max] or an allocation bound); for that "
            "time the linearisation does not hold.",
            f"*drifts*: the thrust split ends more than {th['DRIFT_ANGLE']:g} rad from "
            f"symmetric, or still moves faster than {T.fmt_sci(1)(th['DRIFT_RATE'])} rad/s "
            f"over the last {100 * th['DRIFT_WINDOW']:g} % of the run: the paper's state "
            "drift.",
            "*tracks*: none of the above."], raw=True)
        + "\nA run whose error is still falling (the tail's second half below "
          f"{100 * (1 - th.get('OFFSET_TOLERANCE', 0.1)):g} % of its first, and above "
          f"{1000 * th['GROWTH_FLOOR']:g} mm) is not yet on the orbit: it is not called "
          "diverging, nor drifting (its split still moves with the error); its reason says "
          "\"still converging\".\n")


@register_pages
def methods_pages(cfg: ReportConfig) -> list[Page]:
    return [Page("methods", "methods", "Allocators, saturation models and verdicts",
                 body=_methods_body)]


# --- speed --------------------------------------------------------------------------------

def _speed_body(data: PageData) -> str:
    if data.config.deterministic:
        return ("\nThis PDF was built with `SOURCE_DATE_EPOCH` set, to be byte-identical from "
                "run to run; wall-clock measurements would differ every time, so they are "
                "left out. Build without it, or run `python benchmarks/bench_simulator.py` "
                "and `python benchmarks/bench_allocators.py`.\n")
    s = data.jobs["speed"]
    cols = [T.Column("steps per second", "10⁶/s", "msps", T.fmt_fixed(2)),
            T.Column("vs pinv", "", "ratio", T.fmt_fixed(2)),
            T.Column("allocate() median", "µs", "alloc_median_us", T.fmt_fixed(1)),
            T.Column("allocate() worst", "µs", "alloc_worst_us", T.fmt_fixed(1))]
    rows = [{**r, "msps": r["steps_per_second"] / 1e6} for r in s["rows"]]
    src, cells = T.table(cols, rows, first="allocator",
                         caption=f"Scenario `{s['scenario']}`, {s['duration']:g} s per run, "
                                 f"fastest of {s['repeats']} interleaved repeats.")
    data.tables["speed"] = {"columns": [c.key for c in cols], "rows": rows, "cells": cells}
    lb, la = s["load_before"], s["load_after"]
    return (
        "\nMeasured in one worker process while the report's other work ran beside it, each "
        "allocator in turn in every repeat, so that the ratios compare like with like; the "
        "absolute numbers depend on the machine and its load. "
        + T.text(f"Machine: {s['cpu']}, {s['cores']} cores available, Python "
                 f"{s['python']}; load average {lb[0]:.2f} / {lb[1]:.2f} / {lb[2]:.2f} "
                 f"(1 / 5 / 15 min) before the measurement, {la[0]:.2f} after.")
        + "\n" + src
        + "\n#note[Steps per second: simulated steps (ode3, three controller evaluations "
          "each) per second of wall time in the compiled loop. allocate(): the Python "
          "entry point timed on states sampled from a 10 s run, fastest of "
          f"{M.TIMING_REPEATS} calls each; it includes the Python call overhead, so it ranks "
          "the methods but is not their cost inside the compiled loop. The full benchmarks: "
          "`benchmarks/bench_simulator.py`, `benchmarks/bench_allocators.py`.]\n")


@register_pages
def speed_pages(cfg: ReportConfig) -> list[Page]:
    jobs = [] if cfg.deterministic else [
        Job("speed", measure_speed, (("duration", 50.0 if cfg.quick else 200.0),), 2.0)]
    return [Page("speed", "speed", "Speed of the allocators in the compiled loop", jobs=jobs,
                 body=_speed_body, new_sheet=False)]


# --- findings -----------------------------------------------------------------------------

def _findings_body(data: PageData) -> str:
    rows, exps, ana = {}, {}, {}
    for pd in (data.report or {}).values():
        e = pd.params.get("experiment")
        if pd.page.section == "experiments" and e is not None:
            rows[e.key] = [o.metrics for o in pd.outcomes()]
            exps[e.key] = e
        if pd.page.section == "analysis" and "job" in pd.params:
            a = pd.jobs[pd.params["job"]]
            ana[pd.page.title] = a.get("data") if a["ok"] else None
    studies = []
    for pd in (data.report or {}).values():
        if pd.page.section == "sweeps" and "job" in pd.params:
            a = pd.jobs[pd.params["job"]]
            if a["ok"] and a["data"].get("finding"):  # claims over many runs, not one start
                studies.append(symbols(a["data"]["finding"]))
    facts = findings(rows, ana, exps) + studies
    data.tables["findings"] = facts
    return f"\n#text(size: 9pt)[{T.bullets(facts)}]\n"


@register_pages
def findings_pages(cfg: ReportConfig) -> list[Page]:
    return [Page("findings", "findings", "Findings from the measured numbers",
                 body=_findings_body, new_sheet=False)]
