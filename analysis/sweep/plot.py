"""The figure of a sweep (``tiltalloc sweep --plot``): the metric against the grid, per allocator.

One panel per allocator, all panels on one scale (shared axes, one colour range), so two
allocators compare at a glance; axis labels carry the key's and the metric's units, and the
title says what was run.

- two grid axes: a heat map of the median over the draws of each grid point;
- one grid axis, or more than two: the metric against the first axis, every run as a dot,
  the median as a line and, where a grid value holds several runs (draws, other axes), the
  25-75 % band;
- no grid (random draws only): the distribution, the same bins in every panel.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from tiltalloc.alloc.loops import LOOPS
from tiltalloc.alloc.references import REFERENCE_KINDS
from tiltalloc.alloc.scenario import SCENARIO_KEYS, loop_keys

from .. import metrics as M

__all__ = ["plot_sweep", "key_unit", "metric_unit", "LOG_METRICS"]

#: metrics spread over decades: drawn on a log scale
LOG_METRICS = ("final_error", "rms_error", "ise", "max_error")

_EXTRA_UNITS = {"ise": "m^2 s", "final_q1": "rad^2/s^2", "final_q2": "rad^2/s^2"}


def metric_unit(metric: str) -> str:
    """The unit of a row's metric, from the comparison table's columns ('' when it has none)."""
    for cols in (M.TABLE_COLUMNS, M.FAULT_COLUMNS, M.NULL_COLUMNS):
        for _, _, unit, key, _, _ in cols:
            if key == metric:
                return unit
    return _EXTRA_UNITS.get(metric, "")


def key_unit(base: dict[str, Any] | None, key: str) -> str:
    """The unit of a scenario key in the key table of the sweep's base scenario."""
    loop = LOOPS.get(base.get("loop")) if isinstance(base, dict) else None
    keys = loop_keys(loop) if loop is not None else SCENARIO_KEYS
    f = keys.get(key)
    if f is not None:
        return f.unit
    if key.startswith("reference.") and isinstance(base, dict):
        cls = REFERENCE_KINDS.get(base.get("reference", {}).get("kind"))
        spec = cls.keys.get(key.split(".", 1)[1]) if cls is not None else None
        m = re.search(r"\[([^\]]+)\]", spec[2]) if spec else None
        return m.group(1) if m else ""
    return ""


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _positions(values) -> tuple[np.ndarray, list[str] | None]:
    """x positions of a grid axis' values: the numbers, or 0, 1, ... for text values."""
    try:
        return np.array([float(v) for v in values]), None
    except (TypeError, ValueError):  # strings (a choice of models), lists
        return np.arange(len(values), dtype=float), [str(v) for v in values]


def plot_sweep(sweep, metric: str = "final_error", fig=None):
    """Draw ``sweep``'s ``metric`` (see the module docstring); returns the figure."""
    import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn
    from matplotlib.colors import LogNorm, Normalize

    spec = sweep.spec
    names = list(spec.allocators)
    t = sweep.rows(["point", "allocator", metric])
    point = t.column("point").to_numpy()
    alloc = np.array(t.column("allocator").to_pylist(), dtype=object)
    val = np.asarray(t.column(metric).to_numpy(zero_copy_only=False), dtype=float)
    S = max(1, spec.samples)
    log = metric in LOG_METRICS
    ok = np.isfinite(val) & (val > 0 if log else True)
    mlabel = _label(metric, metric_unit(metric))
    fig = fig or plt.figure(figsize=(4.2 * len(names), 3.8), layout="constrained")
    grid = spec.grid
    axes = fig.subplots(1, len(names), squeeze=False, sharex=True, sharey=True)[0]
    if len(grid) == 2:
        (x, xt), (y, yt) = _positions(grid[1].values), _positions(grid[0].values)
        cells = np.full((len(names), *spec.shape), np.nan)
        for n, name in enumerate(names):
            for g in range(int(np.prod(spec.shape))):
                v = val[(alloc == name) & ok & (point // S == g)]
                if v.size:
                    cells[(n, *np.unravel_index(g, spec.shape))] = np.median(v)
        fin = cells[np.isfinite(cells)]
        lo, hi = (fin.min(), fin.max()) if fin.size else (1.0, 10.0)
        norm = LogNorm(lo, max(hi, lo * 1.0001)) if log else Normalize(lo, hi)
        for ax, c in zip(axes, cells, strict=True):
            im = ax.pcolormesh(np.arange(len(x) + 1), np.arange(len(y) + 1), c, norm=norm,
                               shading="flat")
            ax.set_xticks(np.arange(len(x)) + 0.5, xt or [f"{v:.3g}" for v in x], fontsize=7)
            ax.set_yticks(np.arange(len(y)) + 0.5, yt or [f"{v:.3g}" for v in y], fontsize=7)
            ax.set_xlabel(_label(grid[1].key, key_unit(spec.base, grid[1].key)))
            ax.set_ylabel(_label(grid[0].key, key_unit(spec.base, grid[0].key)))
        fig.colorbar(im, ax=list(axes), label=f"median {mlabel}" if S > 1 else mlabel)
        what = f"{grid[0].key} x {grid[1].key}"
    elif grid:
        x, xt = _positions(grid[0].values)
        first = np.unravel_index(point // S, spec.shape)[0] if len(grid) > 1 else point // S
        for ax, name in zip(axes, names, strict=True):
            sel = (alloc == name) & ok
            ax.plot(x[first[sel]], val[sel], ".", color="0.6", ms=3, label="each run")
            per = [val[sel & (first == i)] for i in range(len(x))]
            has = [i for i, v in enumerate(per) if v.size]
            med = [np.median(per[i]) for i in has]
            if any(per[i].size > 1 for i in has):
                ax.fill_between(x[has], [np.quantile(per[i], 0.25) for i in has],
                                [np.quantile(per[i], 0.75) for i in has], alpha=0.25,
                                color="C0", lw=0, label="25-75 %")
            ax.plot(x[has], med, "o-", color="C0", label="median")
            if xt:
                ax.set_xticks(x, xt)
            ax.set_xlabel(_label(grid[0].key, key_unit(spec.base, grid[0].key)))
            ax.set_ylabel(mlabel)
            if log:
                ax.set_yscale("log")
        axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
        what = grid[0].key + (" (the other grid axes and the draws pooled)" if len(grid) > 1
                              else "")
    else:
        v = val[ok]
        if log:
            bins = np.geomspace(v.min(), v.max() * 1.0001, 41) if v.size else 40
        else:
            bins = np.histogram_bin_edges(v, 40) if v.size else 40
        for ax, name in zip(axes, names, strict=True):
            ax.hist(val[(alloc == name) & ok], bins=bins)
            ax.set_xlabel(mlabel)
            ax.set_ylabel("runs")
            if log:
                ax.set_xscale("log")
        what = "random draws"
    for ax, name in zip(axes, names, strict=True):
        ax.set_title(name)
    draws = f"{spec.samples} random draws per grid point" if spec.samples else "grid only"
    fig.suptitle(f"sweep of {spec.scenario}: {mlabel} over {what}; {sweep.n_written} runs, "
                 f"{draws}, {spec.duration:g} s each", fontsize=9)
    return fig
