"""Pages of the report: experiment grids, tables, text and failure pages, one style.

Every page is a :class:`matplotlib.figure.Figure` built without pyplot (no global state, no
GUI), A4 landscape, in the toolkit's shared style (:func:`alloc.plotting.style`) extended
for print by :func:`report_style`.  The panels reproduce the content of the paper's figures
(trajectory, position error, omega^2, thrust direction with phi +- theta and the direction
to the centre) and label every axis with its unit.
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from tiltalloc.alloc.plotting import (
    panel_direction,
    panel_error,
    panel_inputs,
    panel_split,
    panel_trajectory,
)

__all__ = ["PAGE_SIZE", "REPORT_STYLE", "report_style", "PANELS", "experiment_page",
           "table_page", "text_page", "failure_page", "new_page", "frame_figure"]

PAGE_SIZE = (11.69, 8.27)  # A4 landscape, inches

#: rc settings added to :data:`alloc.plotting.STYLE` for print (sizes in points at A4).
REPORT_STYLE = {
    "font.size": 8,
    "axes.titlesize": 8.5,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 6.5,
    "legend.framealpha": 0.8,
    "lines.linewidth": 1.0,
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "svg.hashsalt": "tiltalloc",   # deterministic ids if a page is saved as SVG
    "pdf.compression": 6,
    "path.simplify": True,
    "agg.path.chunksize": 20000,
    "axes.formatter.limits": (-3, 4),
    "axes.prop_cycle": __import__("cycler").cycler(
        color=["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"]),
}


@contextmanager
def report_style() -> Iterator[None]:
    """The toolkit's shared plot style (:func:`alloc.plotting.style`) plus print sizes."""
    import matplotlib as mpl

    from tiltalloc.alloc.plotting import style

    with style(), mpl.rc_context(REPORT_STYLE):
        yield


def new_page(title: str, subtitle: str = ""):
    """An empty A4 landscape figure with a page title."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=PAGE_SIZE)
    fig.suptitle(title, fontsize=12, fontweight="bold", x=0.02, ha="left", y=0.985)
    if subtitle:
        fig.text(0.02, 0.952, "\n".join(textwrap.wrap(subtitle, 190)), fontsize=8, ha="left",
                 va="top", color="0.25", linespacing=1.3)
    return fig


# --- panels -------------------------------------------------------------------------------

#: panel name -> (row label, drawing function)
PANELS: dict[str, tuple[str, Any]] = {
    "trajectory": ("trajectory", panel_trajectory),
    "error": ("position error", panel_error),
    "inputs": ("inputs squared", panel_inputs),
    "direction": ("thrust direction", panel_direction),
    "split": ("thrust split", panel_split),
}


def experiment_page(title: str, subtitle: str, columns: Sequence[tuple[str, Any]],
                    rows: Sequence[tuple[str, str]], window: tuple[float, float] | None = None,
                    verdicts: dict[str, str] | None = None, note: str = ""):
    """One paper experiment: a row per paper figure, a column per allocator.

    Parameters
    ----------
    title, subtitle : str
        Page title and the line under it.
    columns : sequence of (label, SimulationResult or None)
        One column per allocator; ``None`` (a failed run) leaves the column with a note.
    rows : sequence of (panel, figure label)
        Panel names from :data:`PANELS` and the paper figure each row reproduces.
    window : (t0, t1), optional
        Time window of the thrust-direction panel (the paper's Fig. 15 shows 1990-2000 s).
    verdicts : dict, optional
        Column label -> verdict, shown in the column title.
    note : str
        A remark printed at the foot of the page.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = new_page(title, subtitle)
    nr, nc = len(rows), len(columns)
    axs = fig.subplots(nr, nc, squeeze=False,
                       gridspec_kw=dict(left=0.07, right=0.985, top=0.885,
                                        bottom=0.085 if note else 0.06,
                                        hspace=0.55, wspace=0.32))
    if note:
        fig.text(0.02, 0.008, "\n".join(textwrap.wrap(note, 200)), fontsize=7.5, ha="left",
                 va="bottom", color="0.25")
    for j, (label, res) in enumerate(columns):
        head = label + (f"  ({verdicts[label]})" if verdicts and label in verdicts else "")
        box = axs[0, j].get_position()
        fig.text(0.5 * (box.x0 + box.x1), 0.915, head, ha="center", va="bottom",
                 fontsize=9.5, fontweight="bold")
        for i, (panel, figlabel) in enumerate(rows):
            ax = axs[i, j]
            name, draw = PANELS[panel]
            if res is None:
                ax.text(0.5, 0.5, "run failed\n(see the comparison table)", ha="center",
                        va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            draw(ax, res, window if panel == "direction" else None)
            sub = name + (f" ({window[0]:g}-{window[1]:g} s)" if panel == "direction"
                          and window else "")
            ax.set_title(f"{figlabel}: {sub}" if figlabel else sub, fontsize=7.5, loc="left")
    return fig


def table_page(title: str, subtitle: str, header_groups: Sequence[str],
               headers: Sequence[str], names: Sequence[str], cells: Sequence[Sequence[str]],
               notes: Sequence[str] = ()):
    """A comparison table (rows = allocators) with notes under it."""
    fig = new_page(title, subtitle)
    ax = fig.add_axes((0.02, 0.40, 0.96, 0.50))
    ax.set_axis_off()
    heads = [h.replace(" [", "\n[") for h in headers]
    col_labels = ["allocator"] + [f"{g}\n{h}" if g else f"\n{h}" for g, h in
                                  zip(header_groups, heads, strict=True)]
    body = [[n, *c] for n, c in zip(names, cells, strict=True)]
    tab = ax.table(cellText=body, colLabels=col_labels, loc="upper center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(7)
    tab.scale(1.0, 2.2)
    for (r, c), cell in tab.get_celld().items():
        cell.set_edgecolor("0.6")
        cell.set_linewidth(0.5)
        if r == 0:
            cell.set_height(cell.get_height() * 1.9)
            cell.set_facecolor("#e8eef7")
            cell.set_text_props(fontweight="bold", fontsize=6.5)
        elif c == len(col_labels) - 1:
            cell.set_text_props(fontweight="bold")
    tab.auto_set_column_width(list(range(len(col_labels))))
    fig.draw_without_rendering()
    bb = tab.get_window_extent().transformed(fig.transFigure.inverted())
    y = bb.y0 - 0.04
    for note in notes:
        for line in textwrap.wrap(note, 180) or [""]:
            fig.text(0.03, y, line, fontsize=7.5, ha="left", va="top", family="monospace"
                     if note.startswith("  ") else None)
            y -= 0.022
    return fig


def text_page(title: str, blocks: Sequence[tuple[str, Sequence[str]]], subtitle: str = "",
              width: int = 125, columns: int = 1):
    """Paragraphs (heading, lines) of text; ``columns`` > 1 flows blocks into columns."""
    fig = new_page(title, subtitle)
    x0, y0 = 0.03, 0.90
    colw = 0.96 / columns
    x, y = x0, y0
    for heading, lines in blocks:
        wrapped = [w for ln in lines for w in (textwrap.wrap(ln, width,
                   subsequent_indent="  ") or [""])]
        need = 0.026 * (1 + len(wrapped))
        if y - need < 0.04 and columns > 1 and x + colw < 0.99:
            x, y = x + colw, y0
        if heading:
            fig.text(x, y, heading, fontsize=9.5, fontweight="bold", ha="left", va="top")
            y -= 0.03
        for ln in wrapped:
            fig.text(x + 0.01, y, ln, fontsize=7.5 if columns > 1 else 8.5, ha="left",
                     va="top", family="monospace" if columns > 1 else None)
            y -= 0.021 if columns > 1 else 0.027
        y -= 0.012
    return fig


def failure_page(title: str, what: str, error: str):
    """A page saying that one analysis failed and why (so nothing is silently lost)."""
    return text_page(title, [("This analysis failed", [what, "", error])])


def frame_figure(fig, title: str, band: float = 0.45):
    """Give a figure made elsewhere (an analysis plot) a title band on top, keeping its layout.

    The figure's own layout is applied once, then frozen; the figure grows by ``band``
    inches and every axes and figure text keeps its place measured from the bottom.
    """
    fig.draw_without_rendering()
    w, h = fig.get_size_inches()
    boxes = [(ax, ax.get_position()) for ax in fig.axes]
    try:
        fig.set_layout_engine("none")
    except Exception:  # noqa: BLE001 - older matplotlib / no engine
        pass
    H = h + band
    fig.set_size_inches(w, H)
    for ax, b in boxes:
        ax.set_position([b.x0, b.y0 * h / H, b.width, b.height * h / H])
    texts = list(fig.texts)
    sup = getattr(fig, "_suptitle", None)
    if sup is not None:
        texts.append(sup)
    for t in texts:
        x, y = t.get_position()
        t.set_position((x, y * h / H))
    fig.text(0.01, 1 - 0.12 / H, title, ha="left", va="top", fontsize=11, fontweight="bold")
    return fig
