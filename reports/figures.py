"""Figures of the report, drawn by matplotlib as SVG for Typst to place on the page.

Every figure is a :class:`matplotlib.figure.Figure` built without pyplot (no global state,
no GUI) in the toolkit's style (:func:`tiltalloc.alloc.plotting.style`) with print sizes
(:func:`report_style`), sized for the text area of an A4 page.  The panels are those of
:mod:`tiltalloc.alloc.plotting` (one set, shared with ``SimulationResult.plot``); every axis names
its unit and every series in a legend is drawn.  :func:`svg_bytes` writes a figure with a fixed
hash salt and no date, so the same data give the same bytes.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from tiltalloc.alloc.plotting import (
    panel_direction,
    panel_error,
    panel_inputs,
    panel_omega,
    panel_split,
    panel_thrust,
    panel_trajectory,
    style,
)

__all__ = ["LANDSCAPE_FIGURE", "PORTRAIT_FIGURE", "REPORT_STYLE", "report_style", "PANELS",
           "font_paths", "row_legends", "LEGEND_MARGIN", "legends_outside",
           "experiment_figure", "svg_bytes", "analysis_figure", "analysis_svg"]

#: figure sizes (inches) that fill the text area of an A4 page under a heading and caption
LANDSCAPE_FIGURE = (10.6, 6.1)
PORTRAIT_FIGURE = (7.0, 4.2)

#: rc settings added to :data:`tiltalloc.alloc.plotting.STYLE` for print (sizes in points at A4).
REPORT_STYLE = {
    # a fixed title height: matplotlib's automatic one measures every tick label of every
    # axes at each draw (a third of a 16-panel page's rendering); no panel has top ticks
    "axes.titley": 1.0,
    "font.size": 7.5,
    "axes.titlesize": 7.5,
    "axes.labelsize": 7,
    "xtick.labelsize": 6.5,
    "ytick.labelsize": 6.5,
    "legend.fontsize": 6,
    "legend.framealpha": 0.8,
    "lines.linewidth": 0.9,
    "figure.dpi": 100,
    "svg.hashsalt": "tiltalloc",   # deterministic element ids
    # text as text, not outlines: converting every glyph to a path was a fifth of a page's
    # drawing; Typst sets it in matplotlib's own DejaVu fonts (:func:`font_paths`)
    "svg.fonttype": "none",
    "path.simplify": True,
    "path.simplify_threshold": 0.5,
    "agg.path.chunksize": 20000,
    "axes.formatter.limits": (-3, 5),
    # as matplotlibrc writes it (parsed by matplotlib), so this table needs no import
    "axes.prop_cycle": "cycler(color=['#1f77b4', '#d62728', '#2ca02c', '#9467bd', "
                       "'#ff7f0e', '#17becf'])",
}


def font_paths() -> list[str]:
    """The folders of the fonts the figures' text names (matplotlib's DejaVu and STIX, which
    its mathtext falls back on), for Typst to set the SVG text in."""
    import matplotlib  # deferred: matplotlib; this module loads without it

    return [os.path.join(matplotlib.get_data_path(), "fonts", "ttf")]


@contextmanager
def report_style() -> Iterator[None]:
    """The toolkit's shared plot style (:func:`tiltalloc.alloc.plotting.style`) plus print sizes."""
    import matplotlib as mpl  # deferred: matplotlib, only when a figure is drawn

    with style(), mpl.rc_context(REPORT_STYLE):
        yield


#: panel name -> (row label, drawing function)
PANELS: dict[str, tuple[str, Any]] = {
    "trajectory": ("trajectory", panel_trajectory),
    "error": ("position error", panel_error),
    "inputs": ("inputs squared", panel_inputs),
    "direction": ("thrust direction", panel_direction),
    "split": ("thrust split", panel_split),
    "thrust": ("realised thrust", panel_thrust),
    "omega": (r"controller's $\omega$", panel_omega),
}


def experiment_figure(columns: Sequence[tuple[str, Any]], rows: Sequence[tuple[str, str]],
                      window: tuple[float, float] | None = None,
                      size: tuple[float, float] = LANDSCAPE_FIGURE,
                      marks: Sequence[tuple[float, str]] = ()):
    """One paper experiment: a row per panel, a column per allocator.

    The report's figure style: the panels of a row share their y-axis (the columns compare
    at a glance); each row's legend sits once, right of the row, outside the data
    (:func:`row_legends`); a panel title names the quantity only -- the paper's figure a
    row reproduces is named in the caption (one numbering: the report's).

    Parameters
    ----------
    columns : sequence of (heading, SimulationResult or None)
        One column per allocator; ``None`` (a failed run) leaves the column with a note.
    rows : sequence of (panel, paper figure)
        Panel names from :data:`PANELS` and the paper figure each row reproduces (``""``:
        none; the caption names it).
    window : (t0, t1), optional
        Time window of the thrust-direction panel (the paper's Fig. 15 shows 1990-2000 s).
    marks : sequence of (t, label)
        Instants marked by a vertical line on every time axis (a propeller fault).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn

    fig = Figure(figsize=size)
    nr, nc = len(rows), len(columns)
    # a fixed grid, not a layout engine: the panels are alike, and constrained layout
    # costs about half of the drawing time of a page; the right margin holds the legends
    top = 1.0 - 0.42 / size[1]
    axs = fig.subplots(nr, nc, squeeze=False, sharey="row", gridspec_kw=dict(
        left=0.62 / size[0], right=1.0 - LEGEND_MARGIN / size[0], top=top,
        bottom=0.42 / size[1], hspace=0.95 * 4 / max(nr, 1) if nr > 1 else 0.0,
        wspace=0.12 if nc > 1 else 0.0))
    for j, (head, res) in enumerate(columns):
        for i, (panel, _figlabel) in enumerate(rows):
            ax = axs[i, j]
            name, draw = PANELS[panel]
            if res is None:
                ax.text(0.5, 0.5, "run failed\n(see the comparison table)", ha="center",
                        va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            draw(ax, res, window if panel == "direction" else None)
            if panel != "trajectory":
                lo, hi = window if panel == "direction" and window else (-math.inf, math.inf)
                for t, label in marks:
                    if lo <= t <= hi:
                        ax.axvline(t, color="k", ls="--", lw=0.7, label=label)
            sub = name + (f" ({window[0]:g}–{window[1]:g} s)" if panel == "direction"
                          and window else "")
            ax.set_title(sub, loc="left")
            if j > 0:  # the row's y-axis is the first column's
                ax.tick_params(labelleft=False)
                ax.set_ylabel("")
            if i == 0:
                ax.annotate(head, (0.5, 1.0), xycoords="axes fraction", xytext=(0, 14),
                            textcoords="offset points", ha="center", va="bottom",
                            fontsize=8.5, fontweight="bold")
    row_legends(axs)
    return fig


#: room right of the last column for the rows' legends [inch]
LEGEND_MARGIN = 1.25


def row_legends(axs) -> None:
    """One legend per row of ``axs`` (a 2-D array of Axes), right of its last panel: outside
    the data, and once (the columns of a row draw the same series).  The legends the panel
    functions drew inside their axes are removed."""
    for row in axs:
        handles: dict[str, Any] = {}
        for ax in row:
            if ax.get_legend() is not None:
                ax.get_legend().remove()
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if not lab.startswith("_"):
                    handles.setdefault(lab, h)
        if handles:
            row[-1].legend(list(handles.values()), list(handles), loc="upper left",
                           bbox_to_anchor=(1.03, 1.0), borderaxespad=0.0)


#: height of one legend row under an analysis figure's axes [inch]
_LEGEND_ROW = 0.14
#: from the bottom of the axes to the top of its legend: room for the tick labels and the
#: axis label [inch]
_LEGEND_DROP = 0.36


def legends_outside(fig) -> float:
    """Move every legend of ``fig`` below its axes (outside the data, under the axis label).

    Returns the height [inch] the legends need below the axes' labels: the caller adds it
    to the figure's bottom margin.
    """
    from matplotlib.transforms import ScaledTranslation  # deferred: matplotlib

    need = 0.0
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None:
            continue
        handles, labels = ax.get_legend_handles_labels()
        leg.remove()
        if not labels:
            continue
        ncol = 2 if max(len(lab) for lab in labels) < 30 else 1
        nrow = math.ceil(len(labels) / ncol)
        anchor = ax.transAxes + ScaledTranslation(0.0, -_LEGEND_DROP, fig.dpi_scale_trans)
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  bbox_transform=anchor, ncol=ncol, borderaxespad=0.0, frameon=False)
        need = max(need, nrow * _LEGEND_ROW + 0.08)
    return need


def svg_bytes(fig) -> bytes:
    """The figure as SVG, without a date (reproducible bytes); releases pyplot figures."""
    buf = io.BytesIO()
    with report_style():
        fig.savefig(buf, format="svg", metadata={"Date": None})
    try:
        import matplotlib.pyplot as plt  # deferred: pyplot, only to release its figures

        plt.close(fig)
    except Exception:  # noqa: BLE001 - a figure built without pyplot
        pass
    return buf.getvalue()


def analysis_figure(result):
    """An analysis result's own ``.plot()``, in the report's style, drawn into a figure of
    the page's width (without pyplot) with the report's fixed margins
    (:class:`.layout.FixedMargins`: no layout pass measuring every label first), its
    legends moved below the axes (:func:`legends_outside`) and the figure made taller by
    the room they take."""
    # deferred: matplotlib (.layout imports it), only when a figure is drawn
    from matplotlib.figure import Figure

    from .layout import FixedMargins  # deferred: matplotlib, as above

    engine = FixedMargins()
    w, h = PORTRAIT_FIGURE[0], PORTRAIT_FIGURE[0] * 0.42
    with report_style():
        fig = result.plot(fig=Figure(figsize=(w, h), layout=engine))
        extra = legends_outside(fig)
        if extra:
            engine.margins["bottom"] += extra
            fig.set_size_inches(w, h + extra)
        # placed once, here: savefig draws a figure twice while it has any layout engine
        engine.execute(fig)
        fig.set_layout_engine(None)
    return fig


def analysis_svg(result) -> bytes:
    """:func:`analysis_figure` as SVG."""
    return svg_bytes(analysis_figure(result))
