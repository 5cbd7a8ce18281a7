"""The report's analysis figures at fixed margins: every label inside the figure and clear of
the other axes (reports.layout.FixedMargins replaced matplotlib's measuring layouts)."""

import importlib

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from tiltalloc.reports import figures as F
from tiltalloc.reports import layout as LY
from tiltalloc.reports import pages as PG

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
