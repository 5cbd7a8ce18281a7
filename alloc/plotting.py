"""Figures of one simulation result (the paper's Fig. 7-10 layout), with shared styling."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_result", "style", "STYLE", "window_slice", "panel_trajectory", "panel_error",
           "panel_inputs", "panel_direction", "panel_split"]

STYLE = {
    "figure.dpi": 110,
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.titlesize": 10,
    "legend.fontsize": 8,
    "lines.linewidth": 1.2,
}


def style():
    """Context manager applying the toolkit's plot style."""
    import matplotlib.pyplot as plt

    return plt.rc_context(STYLE)


# One function per panel (ax, result, window=None), shared by :func:`plot_result` and the
# report's experiment pages.

def window_slice(res, window: tuple[float, float] | None) -> slice:
    """Rows of ``res`` with window[0] <= t <= window[1] (all rows when window is None)."""
    t = res["t"]
    if window is None:
        return slice(None)
    m = np.flatnonzero((t >= window[0]) & (t <= window[1]))
    return slice(m[0], m[-1] + 1) if m.size else slice(None)


def panel_trajectory(ax, res, window=None) -> None:
    ax.plot(res["x_ref"], res["y_ref"], "k--", lw=0.8, label="reference")
    ax.plot(res["x"], res["y"], label="vehicle")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.legend(loc="upper right")


def panel_error(ax, res, window=None) -> None:
    t, e = res["t"], np.abs(res["err"])
    pos = e > 0  # the run starts on the reference: log scale from the first nonzero error
    ax.semilogy(t[pos], e[pos], label="|p_ref - p|")
    ax.set(xlabel="t [s]", ylabel="position error [m]")


def panel_inputs(ax, res, window=None) -> None:
    t = res["t"]
    ax.plot(t, res.q1, label=r"$\omega_1^2$")
    ax.plot(t, res.q2, label=r"$\omega_2^2$")
    ax.set(xlabel="t [s]", ylabel=r"$\omega^2$ [rad$^2$/s$^2$]")
    ax.legend(loc="best")


def panel_direction(ax, res, window=None) -> None:
    sl = window_slice(res, window)
    t = res["t"]
    sc = res.scenario
    veh = sc.vehicle
    phi = np.unwrap(veh.mid_line(res["alpha"]))
    beta = sc.reference.centre_direction(t)
    # show angles modulo a common multiple of 2 pi so that long runs stay readable
    t, phi, beta = t[sl], phi[sl], beta[sl]
    shift = 2 * np.pi * np.floor(beta[0] / (2 * np.pi)) if len(beta) else 0.0
    # the mid line and the direction to the centre are angles: bring phi to the same turn
    turns = int(np.round(np.mean(beta - phi) / (2 * np.pi))) if len(beta) else 0
    phi = phi + 2 * np.pi * turns
    if turns:
        ax.text(0.98, 0.04, rf"$\varphi$ shown {turns:+d}$\times 2\pi$", transform=ax.transAxes,
                ha="right", va="bottom", fontsize=6.5, color="0.3")
    ax.plot(t, beta - shift, color="#1f77b4", label="to centre")
    ax.plot(t, phi - shift, color="#ff7f0e", label=r"mid line $\varphi$")
    ax.plot(t, phi + veh.theta - shift, ":", color="#bcbd22", label=r"$\varphi+\theta$")
    ax.plot(t, phi - veh.theta - shift, ":", color="#9467bd", label=r"$\varphi-\theta$")
    ax.set(xlabel="t [s]", ylabel="angle [rad]")
    ax.legend(loc="best", ncol=2)


def panel_split(ax, res, window=None) -> None:
    t = res["t"]
    th = res.scenario.vehicle.theta
    ax.plot(t, res["split"], label=r"split $\delta$")
    ax.axhline(th, color="0.5", ls=":", lw=0.8, label=r"$\pm\theta$")
    ax.axhline(-th, color="0.5", ls=":", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="split angle [rad]")
    ax.legend(loc="best")


def plot_result(result, fig=None):
    """Trajectory, position error, omega^2 and thrust direction of one run.

    The thrust-direction panel shows the mid line phi, its admissible bounds phi +- theta
    and the direction to the centre of the circle, as in the paper's Fig. 10.
    """
    import matplotlib.pyplot as plt

    with style():
        if fig is None:
            fig = plt.figure(figsize=(10, 7))
        axs = fig.subplots(2, 2)
        titles = ("Trajectory", "Position error", "Inputs squared", "Thrust direction")
        panels = (panel_trajectory, panel_error, panel_inputs, panel_direction)
        for ax, title, panel in zip(axs.flat, titles, panels, strict=True):
            panel(ax, result)
            ax.set_title(title)
        fig.suptitle(f"{result.scenario.name} + {result.allocator}")
        fig.tight_layout()
    return fig
