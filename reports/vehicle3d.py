"""The report's section on the 3-D vehicle (issue 22, item 5): the tilt-rotor quadrotor.

The three built-in tilt-rotor scenarios (the level circle, the rotated ellipse, the circle
under an attitude wobble) with ``pinv``, ``nullspace``, ``qp`` and ``gait``, over 10 s and
over the long run (2000 s; 300 s in the quick report).  A landscape page per scenario and
length: a column per allocator, rows the 3-D path, the position error, omega_i, alpha_i and
the two null-space coordinates at hover (alternating tilt, alternating thrust).  Then one table of
the drift per period of both coordinates, by path and allocator, from the long runs.

The drift numbers come from the runs' metrics, computed in the workers on the whole run
(:meth:`tiltalloc.alloc.tilt3d.result.Result3D.drift_per_period`); the figures from the runs
thinned to :data:`.pages.PLOT_ROWS` rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from tiltalloc.analysis import metrics as M

from . import typeset as T
from .figures import LANDSCAPE_FIGURE, LEGEND_MARGIN, report_style, row_legends
from .pages import (
    PLOT_ROWS,
    SECTIONS,
    Page,
    PageData,
    ReportConfig,
    Section,
    experiment_runs,
    register_pages,
)

__all__ = ["SCENARIOS_3D", "ALLOCATORS_3D", "ROWS_3D", "long_duration", "vehicle3d_figure",
           "drift_rows", "vehicle3d_plan", "vehicle3d_pages"]

SCENARIOS_3D = ("tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble")
ALLOCATORS_3D = ("pinv", "nullspace", "qp", "gait")
ROWS_3D = ("path", "error", "omega", "alpha", "tilt", "thrust")
_ROW_TITLES = {"path": "3-D path", "error": "tracking errors",
               "omega": r"propeller speeds $\omega_i$", "alpha": r"tilts $\alpha_i$",
               "tilt": r"alternating tilt $(\alpha_1-\alpha_2+\alpha_3-\alpha_4)/4$",
               "thrust": r"alternating thrust $(w_1-w_2+w_3-w_4)/4$"}

if not any(s.key == "vehicle3d" for s in SECTIONS):  # before speed and findings
    SECTIONS.insert(next(i for i, s in enumerate(SECTIONS) if s.key == "speed"), Section(
        "vehicle3d", "The 3-D vehicle",
        "The tilt-rotor quadrotor (design section 10: Ryll et al.'s model, the parameters of "
        "Shen & Tsuchiya's simulator, 8 inputs): the paper's FL3 in 3-D on the three built-in "
        "paths, with each allocator. Its state drift lives in the two null-space coordinates "
        "of the actuator state at hover, the alternating tilt (α₁ − α₂ + α₃ − α₄)/4 and the "
        "alternating thrust (w₁ − w₂ + w₃ − w₄)/4, w = ω²; `gait` prescribes both (held at "
        "their start values here)."))


def long_duration(cfg: ReportConfig) -> float:
    return 300.0 if cfg.quick else 2000.0


def _runs(scenario: str, duration: float, cfg: ReportConfig):
    keep = PLOT_ROWS // 3 if cfg.quick else PLOT_ROWS
    return experiment_runs(scenario, duration, ALLOCATORS_3D, keep=keep)


#: the long runs' speed and tilt panels show the last periods: 2000 s of a 2π-s oscillation is
#: a solid band
_WINDOW_PERIODS = 2


def _window(res) -> tuple[float, float] | None:
    """(t0, t1) of the last :data:`_WINDOW_PERIODS` reference periods of a long run, else
    None (the whole run)."""
    period = float(res.scenario.data["reference"].get("period", 0.0) or 0.0)
    t1 = float(res.t[-1])
    if period <= 0 or t1 < 6 * _WINDOW_PERIODS * period:
        return None
    return (t1 - _WINDOW_PERIODS * period, t1)


def _in(res, window):
    return slice(None) if window is None else res.t >= window[0]


def _panel_path(ax, res) -> None:
    ax.plot(res["x"], res["y"], res["z"], lw=0.8)
    ax.plot(res["x_ref"], res["y_ref"], res["z_ref"], "--", lw=0.6, color="0.5")
    ax.set_xlabel("x [m]", labelpad=-9, fontsize=6)
    ax.set_ylabel("y [m]", labelpad=-9, fontsize=6)
    ax.set_zlabel("z [m]", labelpad=-9, fontsize=6)
    ax.locator_params(nbins=3)  # a small panel: three ticks per axis stay legible
    ax.tick_params(pad=-3, labelsize=5.5)
    zr = np.ptp(np.concatenate([res["z"], res["z_ref"]]))
    if zr < 1e-3:  # a level path: a flat box, not the rounding of z blown up
        z0 = float(np.mean(res["z_ref"]))
        ax.set_zlim(z0 - 0.5, z0 + 0.5)


def _panel_error(ax, res) -> None:
    t = res.t
    for key, label in (("err", "position [m]"), ("att_err", "attitude [rad]")):
        e = np.abs(res[key])
        pos = e > 0
        ax.semilogy(t[pos], e[pos], label=label)
    ax.set(xlabel="t [s]", ylabel="error")
    ax.legend(loc="best")


def _panel_omega(ax, res) -> None:
    om = res.omegas()
    k = _in(res, _window(res))
    for i in range(om.shape[1]):
        ax.plot(res.t[k], om[k, i], label=rf"$\omega_{i + 1}$")
    ax.set(xlabel="t [s]", ylabel="rad/s")
    ax.legend(loc="best", ncol=2)


def _panel_alpha(ax, res) -> None:
    al = res.tilts()
    k = _in(res, _window(res))
    for i in range(al.shape[1]):
        ax.plot(res.t[k], al[k, i], label=rf"$\alpha_{i + 1}$")
    ax.set(xlabel="t [s]", ylabel="rad")
    ax.legend(loc="best", ncol=2)


def _panel_tilt(ax, res) -> None:
    ax.plot(res.t, res.null_space_series()["alternating_tilt"], color="C0")
    ax.set(xlabel="t [s]", ylabel="rad")


def _panel_thrust(ax, res) -> None:
    ax.plot(res.t, res.null_space_series()["alternating_thrust"], color="C1")
    ax.set(xlabel="t [s]", ylabel="rad²/s²")


_DRAW = {"path": _panel_path, "error": _panel_error, "omega": _panel_omega,
         "alpha": _panel_alpha, "tilt": _panel_tilt, "thrust": _panel_thrust}


def vehicle3d_figure(data: PageData):
    """The page's figure: a column per allocator, a row per panel of :data:`ROWS_3D`."""
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn

    cols = [(f"{o.metrics.allocator} ({o.metrics.verdict})", o.result)
            for o in data.outcomes()]
    size = (LANDSCAPE_FIGURE[0], LANDSCAPE_FIGURE[1] + 0.5)  # a taller path row
    with report_style():
        fig = Figure(figsize=size)
        nr, nc = len(ROWS_3D), len(cols)
        # the 3-D path gets twice a row's height: at one row its axes were unreadable
        gs = fig.add_gridspec(nr, nc, left=0.7 / size[0],
                              right=1.0 - LEGEND_MARGIN / size[0],
                              top=1.0 - 0.3 / size[1], bottom=0.42 / size[1],
                              hspace=1.3, wspace=0.12,
                              height_ratios=[1.8 if r == "path" else 1.0 for r in ROWS_3D])
        grid = np.empty((nr, nc), dtype=object)
        for j, (head, res) in enumerate(cols):
            for i, row in enumerate(ROWS_3D):
                flat = row != "path"
                share = grid[i, 0] if flat and j > 0 else None  # a row shares its y-axis
                ax = fig.add_subplot(gs[i, j], projection=None if flat else "3d",
                                     sharey=share)
                grid[i, j] = ax
                if res is None:
                    ax.set_axis_off()
                    ax.text2D(0.5, 0.5, "run failed", transform=ax.transAxes) \
                        if row == "path" else ax.text(0.5, 0.5, "run failed",
                                                      transform=ax.transAxes)
                    continue
                _DRAW[row](ax, res)
                if row == "path":  # the column's head; the caption names the row
                    ax.text2D(0.5, 1.02, head, transform=ax.transAxes, ha="center",
                              va="bottom", fontsize=8.5, fontweight="bold")
                else:
                    win = _window(res) if row in ("omega", "alpha") else None
                    ax.set_title(_ROW_TITLES[row] + (f" ({win[0]:.0f}–{win[1]:.0f} s)"
                                                     if win else ""), loc="left")
                    if j > 0:
                        ax.tick_params(labelleft=False)
                        ax.set_ylabel("")
        row_legends(grid[1:])  # the 3-D path row has no legend
    return fig


def _caption(scenario: str, duration: float) -> Callable[[PageData], str]:
    def cap(data: PageData) -> str:
        res = next((o.result for o in data.outcomes() if o.result is not None), None)
        win = _window(res) if res is not None else None
        return (f"Scenario `{scenario}`, {duration:g} s, adaptive Dormand–Prince 5(4) "
                "(rtol = atol = 10⁻⁹), a column per allocator with its verdict. Rows: the "
                "path in 3-D (dashed: the reference), the position and attitude errors, "
                "the propeller speeds ω#sub[i] and tilts α#sub[i]"
                + (f" over the last {_WINDOW_PERIODS} periods ({win[0]:.0f}–{win[1]:.0f} s)"
                   if win else "")
                + ", the alternating tilt and the alternating thrust (w = ω²) over the "
                  "whole run.")
    return cap


def drift_rows(data: PageData) -> list[dict]:
    """One row per (path, allocator) of the long runs: each coordinate's change over the
    last period and its mean change per period over the tail, with the verdict."""
    rows = []
    for o in data.outcomes():
        m = o.metrics
        raw = m.extra.get("drift_per_period_raw", {})
        row = {"name": f"{o.spec.scenario} + {m.allocator}", "verdict": m.verdict,
               "tilt_last": raw.get("alternating_tilt", math.nan),
               "thrust_last": raw.get("alternating_thrust", math.nan),
               "null_drift": m.null_drift}
        res = o.result
        if res is not None and len(res.t) > 1 and not m.error:
            period = float(res.scenario.data["reference"]["period"])
            t0 = m.tail_start
            ser = res.null_space_series()
            n = (res.t[-1] - t0) / period
            for key, name in (("tilt_mean", "alternating_tilt"),
                              ("thrust_mean", "alternating_thrust")):
                c = ser[name]
                row[key] = float((c[-1] - np.interp(t0, res.t, c)) / n) if n > 0 else math.nan
        rows.append(row)
    return rows


def _drift_body(long: float) -> Callable[[PageData], str]:
    def body(data: PageData) -> str:
        rows = drift_rows(data)
        sci = T.fmt_sci(2)
        cols = [T.Column("last period", "rad", "tilt_last", sci, "alternating tilt"),
                T.Column("mean / period", "rad", "tilt_mean", sci, "alternating tilt"),
                T.Column("last period", "rad²/s²", "thrust_last", sci, "alternating thrust"),
                T.Column("mean / period", "rad²/s²", "thrust_mean", sci,
                         "alternating thrust"),
                T.Column("null/period", "", "null_drift", sci, "normalised"),
                T.Column("verdict", "", "verdict", str, "", "left")]
        src, cells = T.table(cols, rows, first="path + allocator",
                             caption=f"Drift per period (2π s) of the null-space coordinates "
                                     f"over {long:g} s, by path and allocator.",
                             font_size="7.5pt")
        data.tables["vehicle3d-drift"] = {"columns": [c.key for c in cols], "rows": rows,
                                          "cells": cells}
        return (src + "\n#note[Last period: the coordinate's change over the run's last "
                "reference period (from the whole run). Mean / period: its change from the "
                f"end of the transient ({M.TRANSIENT_TIME:g} s) to the end, divided by the "
                "periods between. Normalised: the larger of the two last-period changes, the "
                "thrust relative to the hover w = m g / 4 K#sub[F]; above "
                f"{M.DRIFT_PER_PERIOD:g} the verdict is `drifts` (section Methods).]\n")
    return body


def vehicle3d_plan(quick: bool = False) -> list[tuple[str, tuple[float, ...]]]:
    """(scenario, durations) of the section's figure pages (a test may shorten it)."""
    long = 300.0 if quick else 2000.0
    return [(sc, (10.0, long)) for sc in SCENARIOS_3D]


@register_pages
def vehicle3d_pages(cfg: ReportConfig) -> list[Page]:
    long = long_duration(cfg)
    out = []
    plan = vehicle3d_plan(cfg.quick)
    if not plan:
        return out
    for sc, durations in plan:
        for dur in durations:
            out.append(Page(f"{sc}-{dur:g}", "vehicle3d", f"{sc} over {dur:g} s",
                            runs=_runs(sc, dur, cfg), figure=vehicle3d_figure,
                            caption=_caption(sc, dur), landscape=True))
    runs = [(f"{sc}/{label}", spec) for sc, _ in plan for label, spec in _runs(sc, long, cfg)]
    out.append(Page("vehicle3d-drift", "vehicle3d", f"Drift per period over {long:g} s",
                    runs=runs, body=_drift_body(long)))
    return out
