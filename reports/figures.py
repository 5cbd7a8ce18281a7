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
           "font_paths",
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
                      size: tuple[float, float] = LANDSCAPE_FIGURE):
    """One paper experiment: a row per panel, a column per allocator.

    Parameters
    ----------
    columns : sequence of (heading, SimulationResult or None)
        One column per allocator; ``None`` (a failed run) leaves the column with a note.
    rows : sequence of (panel, paper figure)
        Panel names from :data:`PANELS` and the paper figure each row reproduces (``""``:
        none).
    window : (t0, t1), optional
        Time window of the thrust-direction panel (the paper's Fig. 15 shows 1990-2000 s).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn

    fig = Figure(figsize=size)
    nr, nc = len(rows), len(columns)
    # a fixed grid, not a layout engine: the panels are alike, and constrained layout
    # costs about half of the drawing time of a page
    top = 1.0 - 0.42 / size[1]
    axs = fig.subplots(nr, nc, squeeze=False, gridspec_kw=dict(
        left=0.62 / size[0], right=1.0 - 0.3 / size[0], top=top, bottom=0.42 / size[1],
        hspace=0.95 * 4 / max(nr, 1) if nr > 1 else 0.0,
        wspace=0.36 if nc > 1 else 0.0))
    for j, (head, res) in enumerate(columns):
        for i, (panel, figlabel) in enumerate(rows):
            ax = axs[i, j]
            name, draw = PANELS[panel]
            if res is None:
                ax.text(0.5, 0.5, "run failed\n(see the comparison table)", ha="center",
                        va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            draw(ax, res, window if panel == "direction" else None)
            sub = name + (f" ({window[0]:g}–{window[1]:g} s)" if panel == "direction"
                          and window else "")
            ax.set_title((f"Fig. {figlabel}: " if figlabel else "") + sub, loc="left")
            if i == 0:
                ax.annotate(head, (0.5, 1.0), xycoords="axes fraction", xytext=(0, 14),
                            textcoords="offset points", ha="center", va="bottom",
                            fontsize=8.5, fontweight="bold")
    return fig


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
    (:class:`.layout.FixedMargins`: no layout pass measuring every label first)."""
    # deferred: matplotlib (.layout imports it), only when a figure is drawn
    from matplotlib.figure import Figure

    from .layout import FixedMargins  # deferred: matplotlib, as above

    engine = FixedMargins()
    with report_style():
        fig = result.plot(fig=Figure(figsize=(PORTRAIT_FIGURE[0], PORTRAIT_FIGURE[0] * 0.42),
                                     layout=engine))
        # placed once, here: savefig draws a figure twice while it has any layout engine
        engine.execute(fig)
        fig.set_layout_engine(None)
    return fig


def analysis_svg(result) -> bytes:
    """:func:`analysis_figure` as SVG."""
    return svg_bytes(analysis_figure(result))
