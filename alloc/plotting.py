"""Figures of one simulation result (the paper's Fig. 7-10 layout), with shared styling."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_result", "style", "STYLE", "window_slice", "panel_trajectory", "panel_error",
           "panel_inputs", "panel_direction", "panel_split", "split_series", "panel_thrust",
           "panel_omega",
           "direction_series", "thrust_series", "vehicle_to_centre", "centre_of", "wrap_angle",
           "finish_layout"]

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
    import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

    return plt.rc_context(STYLE)


def finish_layout(fig) -> None:
    """Lay out a result's figure: matplotlib's tight layout, unless the figure has a layout
    engine of its own -- the caller's choice (a document's fixed margins, say)."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()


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
    ax.semilogy(t[pos], e[pos], label=r"$|p_\mathrm{ref} - p|$")
    ax.set(xlabel="t [s]", ylabel="position error [m]")


def panel_inputs(ax, res, window=None) -> None:
    t = res["t"]
    ax.plot(t, res.q1, label=r"$\omega_1^2$")
    ax.plot(t, res.q2, label=r"$\omega_2^2$")
    ax.set(xlabel="t [s]", ylabel=r"$\omega^2$ [rad$^2$/s$^2$]")
    ax.legend(loc="best")


def centre_of(scenario) -> np.ndarray:
    """Centre of the scenario's reference (``reference.centre`` as a method or a value)."""
    c = getattr(scenario.reference, "centre", None)
    c = c() if callable(c) else c
    if c is None:
        c = scenario.get("reference.centre")
    return np.asarray(c, dtype=float).reshape(2)


def vehicle_to_centre(res) -> np.ndarray:
    """Direction from the vehicle (not the reference point) to the centre: the paper's
    Fig. 11 angle, unwrapped."""
    c = centre_of(res.scenario)
    return np.unwrap(np.arctan2(c[1] - res["y"], c[0] - res["x"]))


def wrap_angle(a):
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)


def direction_series(res, window=None) -> dict[str, np.ndarray]:
    """The thrust-direction panel's data: time, and the mid line phi and its admissible
    bounds phi +- theta measured from the direction from the vehicle to the centre.

    Both angles grow by Omega t; their difference is what the paper's Fig. 10/15/23 are
    read for, and it stays visible on any time scale (unwrapped angles would overlap).
    The difference is wrapped into (-pi, pi]: a direction a whole turn away is the same
    direction (unwrapped, a vehicle that circled the centre once read 2 pi away from
    it).  Where the wrap jumps, the series holds a NaN so that no line joins the two sides.
    """
    sl = window_slice(res, window)
    veh = res.scenario.vehicle
    rel = wrap_angle(veh.mid_line(res["alpha"]) - vehicle_to_centre(res))[sl]
    t = res["t"][sl]
    jump = np.flatnonzero(np.abs(np.diff(rel)) > np.pi) + 1
    rel = np.insert(rel, jump, np.nan)
    t = np.insert(t, jump, 0.5 * (t[jump - 1] + t[jump]) if jump.size else [])
    return {"t": t, "mid": rel, "upper": rel + veh.theta, "lower": rel - veh.theta}


def panel_direction(ax, res, window=None) -> None:
    d = direction_series(res, window)
    ax.axhline(0.0, color="#1f77b4", lw=1.2, label="to centre (0)")
    ax.plot(d["t"], d["mid"], color="#ff7f0e", label=r"mid line $\varphi$")
    ax.plot(d["t"], d["upper"], ":", color="#bcbd22", label=r"$\varphi+\theta$")
    ax.plot(d["t"], d["lower"], ":", color="#9467bd", label=r"$\varphi-\theta$")
    ax.set(xlabel="t [s]", ylabel="angle from centre dir. [rad]")
    if np.nanmax(np.abs(d["mid"]), initial=0.0) > np.pi / 2:
        # the angle is wrapped: mark ±π, where a line leaves the panel and comes back on
        # the other side (the same direction), and read the axis in fractions of π
        for y in (-np.pi, np.pi):
            ax.axhline(y, color="0.6", lw=0.5, ls="--")
        ax.set_yticks([-np.pi, -np.pi / 2, 0.0, np.pi / 2, np.pi],
                      [r"$-\pi$", r"$-\pi/2$", "0", r"$\pi/2$", r"$\pi$"])
    ax.legend(loc="best", ncol=2)


def thrust_series(res) -> dict[str, np.ndarray]:
    """Thrust each propeller really gives, F_i [N], under the run's saturation model and
    after a lost propeller's fault (``fault.kind = loss``: its ``fault.effectiveness`` share).

    ``clip`` and ``clamp``: K_F max(omega_i, 0)^2 (a propeller spinning backwards in the
    controller's model gives no thrust); ``none``: K_F omega_i^2.  omega^2 of the
    controller's omega would climb back after a crossing and read as a recovery.
    """
    sc = res.scenario
    k_f = np.asarray(sc.vehicle.k_f, dtype=float) * np.ones(2)
    try:  # a realism key may give the plant other coefficients than the controller's
        plant_kf = sc.get("plant.k_f")
    except Exception:  # noqa: BLE001 - key absent: the model's K_F
        plant_kf = None
    if plant_kf is not None:  # None: the plant uses the model's K_F
        k_f = np.asarray(plant_kf, dtype=float) * np.ones(2)
    try:
        sat = str(sc.get("plant.saturation"))
    except Exception:  # noqa: BLE001
        sat = "clip"
    w1, w2 = res["omega1"], res["omega2"]
    if sat != "none":
        w1, w2 = np.maximum(w1, 0.0), np.maximum(w2, 0.0)
    F = [k_f[0] * w1 ** 2, k_f[1] * w2 ** 2]
    try:  # a lost propeller gives its effectiveness' fraction of the thrust from the fault on
        t_f, kind = float(sc.get("fault.time")), str(sc.get("fault.kind"))
        i, eff = int(sc.get("fault.propeller")) - 1, float(sc.get("fault.effectiveness"))
    except Exception:  # noqa: BLE001 - a loop without the fault keys
        t_f, kind = np.inf, ""
    if np.isfinite(t_f) and kind == "loss":
        F[i] = np.where(res["t"] >= t_f, eff * F[i], F[i])
    return {"t": res["t"], "F1": F[0], "F2": F[1], "saturation": sat}


def panel_thrust(ax, res, window=None) -> None:
    d = thrust_series(res)
    ax.plot(d["t"], d["F1"], label=r"$F_1$")
    ax.plot(d["t"], d["F2"], label=r"$F_2$")
    ax.set(xlabel="t [s]", ylabel="realised thrust [N]")
    ax.legend(loc="best", title=f"plant: {d['saturation']}", title_fontsize="small")


def panel_omega(ax, res, window=None) -> None:
    t = res["t"]
    ax.plot(t, res["omega1"], label=r"$\omega_1$")
    ax.plot(t, res["omega2"], label=r"$\omega_2$")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set(xlabel="t [s]", ylabel=r"controller's $\omega$ [rad/s]")
    ax.legend(loc="best")


def split_series(res) -> dict[str, np.ndarray]:
    """The split angle delta over time, NaN where both realised thrusts are zero: the net
    thrust has no direction there, so its angle from the mid line is undefined (drawn as a
    gap, not as the 0 the simulator records)."""
    d = thrust_series(res)
    split = np.array(res["split"], dtype=float)
    split[(d["F1"] <= 0.0) & (d["F2"] <= 0.0)] = np.nan
    return {"t": res["t"], "split": split}


def panel_split(ax, res, window=None) -> None:
    d = split_series(res)
    t = d["t"]
    th = res.scenario.vehicle.theta
    ax.plot(t, d["split"], label=r"split $\delta$")
    ax.axhline(th, color="0.5", ls=":", lw=0.8, label=r"$\pm\theta$")
    ax.axhline(-th, color="0.5", ls=":", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="split angle [rad]")
    ax.legend(loc="best")


def plot_result(result, fig=None):
    """Trajectory, position error, omega^2 and thrust direction of one run.

    The thrust-direction panel shows the mid line phi and its admissible bounds phi +- theta
    measured from the direction from the vehicle to the centre (the paper's Fig. 10).
    """
    import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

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
        finish_layout(fig)
    return fig
