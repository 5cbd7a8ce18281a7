"""Figures of one simulation result (the paper's Fig. 7-10 layout), with shared styling."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_result", "style"]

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
        t = result["t"]
        sc = result.scenario
        ref = sc.reference
        ax = axs[0, 0]
        ax.plot(result["x_ref"], result["y_ref"], "k--", lw=0.8, label="reference")
        ax.plot(result["x"], result["y"], label="vehicle")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="x [m]", ylabel="y [m]", title="Trajectory")
        ax.legend(loc="best")
        ax = axs[0, 1]
        ax.semilogy(t, np.maximum(result["err"], 1e-12))
        ax.set(xlabel="t [s]", ylabel="|p_ref - p| [m]", title="Position error")
        ax = axs[1, 0]
        ax.plot(t, result.q1, label=r"$\omega_1^2$")
        ax.plot(t, result.q2, label=r"$\omega_2^2$")
        ax.set(xlabel="t [s]", ylabel=r"$\omega^2$ [rad$^2$/s$^2$]", title="Inputs squared")
        ax.legend(loc="best")
        ax = axs[1, 1]
        veh = sc.vehicle
        phi = veh.mid_line(result["alpha"])
        beta = ref.centre_direction(t)
        wrap = np.unwrap
        ax.plot(t, wrap(beta), label="to centre")
        ax.plot(t, wrap(phi), label=r"mid line $\varphi$")
        ax.plot(t, wrap(phi) + veh.theta, ":", label=r"$\varphi+\theta$")
        ax.plot(t, wrap(phi) - veh.theta, ":", label=r"$\varphi-\theta$")
        ax.set(xlabel="t [s]", ylabel="angle [rad]", title="Thrust direction")
        ax.legend(loc="best")
        fig.suptitle(f"{sc.name} + {result.allocator}")
        fig.tight_layout()
    return fig
