"""A layout engine for the report's figures: the grid of axes at fixed margins.

matplotlib's tight and constrained layouts measure every tick label in a draw of the figure
before the real one: about half of the time of an analysis figure.  The report's text sizes
are fixed (:data:`.figures.REPORT_STYLE`), so fixed margins do without the measuring; the
report's tests check that every label of every analysis figure still lies inside the figure
and clear of the other axes.
"""

from __future__ import annotations

from matplotlib.layout_engine import LayoutEngine

__all__ = ["FixedMargins"]


class FixedMargins(LayoutEngine):
    """Place a figure's grid of axes at fixed margins.

    Parameters
    ----------
    left, right, bottom, top : float
        Margins around the grid [inch]; ``suptitle`` is added on top when the figure has
        one.
    wspace, hspace : float
        Gaps between the columns and between the rows of axes [inch].
    """

    _adjust_compatible = True
    _colorbar_gridspec = True

    def __init__(self, left: float = 0.62, right: float = 0.2, bottom: float = 0.45,
                 top: float = 0.28, wspace: float = 0.8, hspace: float = 0.6,
                 suptitle: float = 0.25) -> None:
        super().__init__()
        self.margins = dict(left=left, right=right, bottom=bottom, top=top, wspace=wspace,
                            hspace=hspace, suptitle=suptitle)

    def execute(self, fig) -> None:
        m = self.margins
        w, h = fig.get_size_inches()
        # a colorbar's gridspec nests inside its parent's cell: the figure's own is the top
        grid = next((ax.get_subplotspec().get_topmost_subplotspec().get_gridspec()
                     for ax in fig.axes if ax.get_subplotspec() is not None), None)
        nr, nc = (grid.nrows, grid.ncols) if grid is not None else (1, 1)
        top = m["top"] + (m["suptitle"] if getattr(fig, "_suptitle", None) else 0.0)
        aw = max((w - m["left"] - m["right"] - (nc - 1) * m["wspace"]) / nc, 1e-3)
        ah = max((h - m["bottom"] - top - (nr - 1) * m["hspace"]) / nr, 1e-3)
        fig.subplots_adjust(left=m["left"] / w, right=1.0 - m["right"] / w,
                            bottom=m["bottom"] / h, top=1.0 - top / h,
                            wspace=m["wspace"] / aw, hspace=m["hspace"] / ah)
