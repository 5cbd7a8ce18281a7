"""The report's figures as a reviewer reads them: the analysis figures at fixed margins with
every label inside the figure and clear of the other axes (reports.layout.FixedMargins
replaced matplotlib's measuring layouts); on every figure of the report no empty axes and no
legend on the data."""

import importlib
import importlib.util
import math

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import QuadMesh
from matplotlib.figure import Figure

from tiltalloc.alloc.engine import default_workers
from tiltalloc.reports import analysis3d as A3
from tiltalloc.reports import figures as F
from tiltalloc.reports import layout as LY
from tiltalloc.reports import pages as PG
from tiltalloc.reports import tasks as RT
from tiltalloc.reports import vehicle3d as V3

# the module-scoped fixture `results` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_report_figures")


def _report_results():
    """The result objects of the quick report's analysis and sweep pages."""
    out = {}
    for page in PG.collect_pages(PG.ReportConfig(quick=True)):
        for job in page.jobs:
            kw = dict(job.kwargs)
            if job.func is not PG.run_analysis or job.label in out:
                continue
            mod, fn = kw.pop("module"), kw.pop("function")
            out[job.label] = getattr(importlib.import_module(mod), fn)(**kw)
    return out


@pytest.fixture(scope="module")
def results():
    return _report_results()


def _label_boxes(fig):
    """(axes, [boxes of its x axis and y axis -- the tick labels drawn, the axis label, the
    offset text -- and of its titles]) per axes, and the figure's box, in display units."""
    FigureCanvasAgg(fig)
    with F.report_style():  # as svg_bytes draws it: tick labels take the style's sizes
        fig.draw_without_rendering()
        r = fig.canvas.get_renderer()
        out = []
        for ax in fig.axes:
            bbs = [a.get_tightbbox(r) for a in (ax.xaxis, ax.yaxis)]
            bbs += [t.get_window_extent(r) for t in (ax.title, ax._left_title, ax._right_title)
                    if t.get_visible() and t.get_text()]
            out.append((ax, [b for b in bbs if b is not None and b.width > 0]))
    return out, fig.bbox


def _misplaced(fig) -> list[str]:
    boxes, frame = _label_boxes(fig)
    bad = []
    for ax, bbs in boxes:
        for bb in bbs:
            if (bb.x0 < frame.x0 - 1 or bb.x1 > frame.x1 + 1 or bb.y0 < frame.y0 - 1
                    or bb.y1 > frame.y1 + 1):
                bad.append(f"a label of {ax.get_label() or ax} leaves the figure: {bb}")
            for other, _ in boxes:
                if other is not ax and bb.overlaps(other.bbox):
                    bad.append(f"a label of {ax} runs into {other}: {bb}")
    return bad


@pytest.mark.slow  # results: every analysis behind the report's figures, 23 s under load
def test_every_label_of_every_analysis_figure_fits(results):
    assert len(results) >= 8  # the analysis pages and the sweep studies
    bad = {k: _misplaced(F.analysis_figure(res)) for k, res in results.items()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad


@pytest.mark.slow  # results: every analysis behind the report's figures, 23 s under load
def test_the_check_sees_a_label_pushed_out(results, monkeypatch):
    """The check can fail: with no room for the labels (y labels off the figure's left edge
    and into the left panel) it reports both."""
    res = next(v for k, v in results.items() if k.startswith("Linear analysis: FL3"))
    real = LY.FixedMargins
    monkeypatch.setattr(LY, "FixedMargins", lambda: real(left=0.02, wspace=0.02))
    bad = _misplaced(F.analysis_figure(res))
    assert any("leaves the figure" in b for b in bad)
    assert any("runs into" in b for b in bad)


# --- no empty axes, no legend on the data ---------------------------------------------------

def _is_3d(ax) -> bool:
    return ax.name == "3d"


def _has_data(ax) -> bool:
    """Something drawn from data: a line of three finite points or more, a non-empty
    collection (scatter, mesh, contour), an image, or a bar (a patch with area)."""
    for ln in ax.lines:
        xy = np.asarray(ln.get_data_3d() if _is_3d(ax) else ln.get_xydata(), dtype=float)
        xy = xy.T if _is_3d(ax) else xy
        if np.count_nonzero(np.all(np.isfinite(xy), axis=1)) >= 3:
            return True
    if any(len(c.get_paths()) or len(c.get_offsets()) for c in ax.collections):
        return True
    if ax.images:
        return True
    return any(getattr(p, "get_height", lambda: 0)() for p in ax.patches)


def _axes_of(fig) -> list:
    """The data axes: not colorbars, not a failed run's switched-off note."""
    return [ax for ax in fig.axes if ax.get_visible() and ax.axison
            and not hasattr(ax, "_colorbar")]


def empty_axes(fig) -> list[str]:
    return [f"empty axes: {ax.get_title(loc='left') or ax.get_title() or ax}"
            for ax in _axes_of(fig) if not _has_data(ax)]


def legends_on_data(fig) -> list[str]:
    """Legends whose box covers a drawn data point of any axes (display coordinates, the
    points inside their axes), or an image or mesh."""
    FigureCanvasAgg(fig)
    with F.report_style():
        fig.draw_without_rendering()
        r = fig.canvas.get_renderer()
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        legends += list(fig.legends)
        bad = []
        for leg in legends:
            box = leg.get_window_extent(r).padded(-1.0)
            for ax in _axes_of(fig):
                if _is_3d(ax) or not box.overlaps(ax.bbox):
                    continue
                if ax.images or any(isinstance(c, QuadMesh) for c in ax.collections):
                    bad.append(f"legend over the map of {ax.get_title()}")
                    continue
                pts = [ln.get_transform().transform(ln.get_xydata()) for ln in ax.lines]
                pts += [c.get_offset_transform().transform(c.get_offsets())
                        for c in ax.collections if len(c.get_offsets())]
                for p in pts:
                    p = p[np.all(np.isfinite(p), axis=1)]
                    inside = ((p[:, 0] >= ax.bbox.x0) & (p[:, 0] <= ax.bbox.x1)
                              & (p[:, 1] >= ax.bbox.y0) & (p[:, 1] <= ax.bbox.y1))
                    p = p[inside]
                    hit = ((p[:, 0] > box.x0) & (p[:, 0] < box.x1) & (p[:, 1] > box.y0)
                           & (p[:, 1] < box.y1))
                    if np.any(hit):
                        bad.append(f"legend {[t.get_text() for t in leg.get_texts()][:3]} "
                                   f"on {int(hit.sum())} points of {ax.get_title(loc='left')}")
                        break
    return bad


@pytest.fixture(scope="module")
def page_figures():
    """The figures of the quick report's experiment and 3-D pages, drawn by the report's
    own figure functions from the report's own runs (the runs only: no analysis, no
    typesetting)."""
    cfg = PG.ReportConfig(quick=True, deterministic=True)
    pages = [p for p in PG.collect_pages(cfg)
             if p.figure in (PG.experiment_figure_job, V3.vehicle3d_figure)]
    tasks = {k: t for k, t in RT.tasks_of(pages).items() if t.kind == "run"}
    results = RT.execute(tasks, cfg, default_workers(len(tasks)), lambda t: None)
    with F.report_style():
        return {p.key: p.figure(RT.page_data(p, cfg, results)) for p in pages}


@pytest.mark.slow  # page_figures: every run of the quick report's figure pages
def test_no_page_figure_has_an_empty_axes_or_a_legend_on_its_data(page_figures):
    assert {"fl3-10", "fl3-fault", "fl4-long", "tiltrotor-10"} <= set(page_figures)
    bad = {k: empty_axes(f) + legends_on_data(f) for k, f in page_figures.items()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad


@pytest.mark.slow  # page_figures, as above
def test_page_figures_share_y_along_a_row_and_mark_the_fault(page_figures):
    fig = page_figures["fl3-10"]
    grid = [ax for ax in fig.axes if not _is_3d(ax)]
    rows: dict[float, list] = {}
    for ax in grid:
        rows.setdefault(round(ax.get_position().y0, 3), []).append(ax)
    for row in rows.values():
        assert len({ax.get_ylim() for ax in row}) == 1, [ax.get_ylim() for ax in row]
    # the panel titles name the quantity; the paper's figure is in the caption
    assert not any("Fig." in ax.get_title(loc="left") for ax in fig.axes)
    fault = page_figures["fl3-fault"]
    titles = [ax.get_title(loc="left") for ax in fault.axes]
    assert any("thrust" in t for t in titles)
    marked = [ax for ax in fault.axes if any(ln.get_label().startswith("fault")
                                            for ln in ax.lines)]
    assert len(marked) >= len(fault.axes) - 1  # every time axis


@pytest.mark.slow  # results: every analysis behind the report's figures, 23 s under load
def test_no_analysis_figure_has_an_empty_axes_or_a_legend_on_its_data(results):
    bad = {}
    for k, res in results.items():
        fig = F.analysis_figure(res)
        found = empty_axes(fig) + legends_on_data(fig)
        if found:
            bad[k] = found
    assert not bad, bad


def test_the_checks_see_an_empty_axes_and_a_legend_on_the_data():
    """The checks can fail: a legend put over the middle of a line, and an axes with only a
    note in it."""
    with F.report_style():
        fig = Figure(figsize=(6, 3))
        a1, a2 = fig.subplots(1, 2)
        t = np.linspace(0, 1, 200)
        a1.plot(t, 0.5 + 0 * t, label="a flat line")
        a1.legend(loc="center")
        a2.text(0.5, 0.5, "no input saturation", transform=a2.transAxes)
    assert legends_on_data(fig) and "a flat line" in legends_on_data(fig)[0]
    assert len(empty_axes(fig)) == 1
    with F.report_style():
        F.row_legends(np.array([[a1]]))  # the report's placement: right of the row
    assert not legends_on_data(fig)


# --- the analysis section's 3-D pages ---------------------------------------------------------

def _analytic_angle_sweep() -> dict:
    """A TEST INPUT shaped like ``AngleSweep.to_dict()``, built from sin 4θ (zeros at 0°, 45°,
    90°), the "simulated" rates 1 % (tilt) and 2 % (thrust) off the "predicted": made up here,
    not results of the toolkit."""
    ang = np.linspace(0.0, 90.0, 19)
    s = np.sin(np.radians(4.0 * ang))
    return {"scenario": "tiltrotor-ellipse", "allocator": "pinv", "angles_deg": ang.tolist(),
            "predicted": {"alternating_tilt": (1e-6 * s).tolist(),
                          "alternating_thrust": (-2.5 * s).tolist()},
            "simulated": {"alternating_tilt": (1.01e-6 * s).tolist(),
                          "alternating_thrust": (-2.45 * s).tolist()}}


def test_the_drift_angle_page_draws_and_reads_an_angle_sweep():
    d = _analytic_angle_sweep()
    with F.report_style():
        fig = A3.drift_angle_figure(d)
    assert len(_axes_of(fig)) == 2
    assert not empty_axes(fig) and not legends_on_data(fig) and not _misplaced(fig)
    # the tilt's ~1e-6 goes into the unit, not into an offset text over the title
    assert "[10⁻⁷ rad/s]" in _axes_of(fig)[0].get_ylabel()
    assert not _axes_of(fig)[0].yaxis.get_offset_text().get_text()
    body = A3.drift_angle_body(d)
    # max |p - s| / max |s|: 0.01e-6 / 1.01e-6 = 0.99 % and 0.05 / 2.45 = 2.0 %
    assert "within 0.99 %" in body and "within 2 %" in body
    assert body.count("vanishes at 0°, 45°, 90°") == 2
    assert body.count("], [") >= 19 * 5 - 1  # a row per angle, five cells each


def test_the_drift_angle_page_runs_on_the_engine_and_says_a_failure(monkeypatch):
    cfg = PG.ReportConfig(quick=True)
    assert "analysis-drift-angle" in {p.key for p in A3.analysis3d_pages(cfg)}
    page = {p.key: p for p in A3.analysis3d_pages(cfg)}["analysis-drift-angle"]
    (job,) = page.jobs
    assert job.func is A3.drift_angle_job
    assert dict(job.kwargs)["angles_deg"] == A3.drift_angles(True)
    assert len(A3.drift_angles(True)) == 7 and len(A3.drift_angles(False)) == 19
    assert [t.kind for t in RT.tasks_of([page]).values()] == ["job", "figure"]
    # a sweep that fails is a page saying so, not a crash
    kw = {**dict(job.kwargs), "scenario": "fl3"}
    d = A3.drift_angle_job(**kw)
    assert not d["ok"] and "planar" in d["error"] and "ellipse_angle_sweep" in d["call"]
    data = PG.PageData(page, cfg, {}, {job.label: d})
    assert page.figure(data) is None and "failed" in page.body(data)
    monkeypatch.setattr(A3, "DRIFT_ANGLE_PAGE", False)
    assert "analysis-drift-angle" not in {p.key for p in A3.analysis3d_pages(cfg)}


@pytest.fixture(scope="module")
def analysis3d_data():
    """The quick report's Floquet and map jobs, done here (in this process)."""
    fl = {A3._key(sc, al): A3.floquet_job(sc, al) for sc, al in A3.floquet_plan(True)}
    maps = [A3.invertibility_job(**m) for m in A3.map_plan(True)]
    return fl, maps


@pytest.mark.slow  # six Floquet analyses of the 3-D loop (its compile when cold)
def test_the_3d_analysis_figures_have_no_empty_axes_nor_legends_on_data(analysis3d_data):
    fl, maps = analysis3d_data
    assert all(d["ok"] for d in fl.values()) and all(m["ok"] for m in maps)
    with F.report_style():
        figs = {"floquet": A3.floquet_figure(fl), "maps": A3.invertibility_figure(maps)}
    bad = {k: empty_axes(f) + legends_on_data(f) + _misplaced(f) for k, f in figs.items()}
    assert not any(bad.values()), bad
    labels = {ln.get_label() for ax in figs["floquet"].axes for ln in ax.lines}
    assert {"pinv: tracking", "pinv: null space", "nullspace: null space"} <= labels
    # the pinv map over two stopped opposite rotors' tilts: its singular curves are the
    # analytic lines alpha1 = alpha3 (mod pi) (docs/theory/invertibility.md)
    pinv_map = next(m for m in maps if m["allocator"] == "pinv")
    assert pinv_map["contours"] and A3._lines_mod_pi(pinv_map) < 1e-6
    gait_map = next(m for m in maps if m["allocator"] == "gait")
    pts = np.vstack([np.asarray(c) for c in gait_map["contours"]])
    assert np.max(np.hypot(pts[:, 0] - math.pi, pts[:, 1] - math.pi)) < 0.8


@pytest.mark.slow  # analysis3d_data, as above
def test_the_3d_analysis_text_says_which_paths_drift(analysis3d_data):
    fl, maps = analysis3d_data
    rows = {r["name"]: r for r in A3.floquet_rows(fl)}
    assert rows["tiltrotor-ellipse + pinv"]["verdict"] == "drifts"
    assert rows["tiltrotor + pinv"]["verdict"] != "drifts"  # the level circle: no drift
    assert all(rows[f"{sc} + nullspace"]["verdict"] == "contracts"
               for sc in A3.FLOQUET_SCENARIOS)
    body = A3.floquet_body(fl)
    assert "`tiltrotor-ellipse`" in body and "#table(" in body
    assert "α₁ = α₃ mod π" in A3.invertibility_body(maps)
