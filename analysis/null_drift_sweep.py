"""How the null-space drift depends on the path: an ellipse's orientation swept on the engine.

:func:`ellipse_angle_sweep` turns a 3-D scenario's path about the vertical through its start
(the scenario key ``reference.rotation``, deg) so that its major axis makes each angle of
``angles_deg`` with the body x axis (rotor 1's arm), and gives for each the predicted rate
(:func:`.null_drift.predicted_rate`, the slow flow at the orbit the start reaches) and the
simulated one (:func:`.null_drift.simulated_rate`, the slope of the once-per-period samples
over periods 4-30).  The angles run as tasks on the sweep engine
(:func:`tiltalloc.analysis.sweep.execute`: in this process, or Dask workers).  Where the
averaged flow vanishes, and why (the 90-degree rotor layout and the (1, -1, 1, -1) sign of the
null vectors against the path's mirror symmetry): ``docs/theory/null-drift.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.scenario import Scenario, resolve_scenario

from .floquet_systems import System3D
from .null_drift import FIT_PERIODS, predicted_rate, simulated_rate
from .sweep import execute

__all__ = ["AngleSweep", "ellipse_angle_sweep", "major_axis_angle", "angle_point"]


def major_axis_angle(sc: Scenario) -> float:
    """The direction [deg, in (-90, 90]] of the major axis of the path's first harmonic in
    the horizontal plane (the left singular vector of [[cos_x, sin_x], [cos_y, sin_y]]),
    after the scenario's own ``reference.rotation``."""
    r = sc.data["reference"]
    A = np.array([[r["cos_x"][0], r["sin_x"][0]], [r["cos_y"][0], r["sin_y"][0]]], float)
    U, sv, _ = np.linalg.svd(A)
    if sv[0] <= 0.0 or math.isclose(sv[0], sv[1], rel_tol=1e-12):
        raise ConfigError(f"scenario {sc.name!r}: its path is not an ellipse in the horizontal "
                          "plane (no major axis); accepted: a 3-D scenario whose first "
                          "harmonic traces an ellipse (e.g. tiltrotor-ellipse)")
    ang = math.degrees(math.atan2(U[1, 0], U[0, 0])) + float(r.get("rotation", 0.0))
    return (ang + 90.0) % 180.0 - 90.0 if ang % 180.0 != 90.0 else 90.0


def angle_point(index: int, scenario: Scenario | str, allocator: str, rotation: float
                ) -> dict[str, Any]:
    """One angle (a task of the engine): predicted and simulated rates [per s] with the
    path turned by ``rotation`` degrees (``reference.rotation``)."""
    sc = resolve_scenario(scenario, allocator, {"reference.rotation": float(rotation)})
    pred, info = predicted_rate(sc)
    sim = simulated_rate(sc)
    # the slope the samples see: F at the coordinates the flow reaches mid-window (the
    # tilt's rate moves with the drifting thrust; for a rate linear in time, exact)
    fl, t0 = info["flow"], info["t"]
    names = list(pred)
    c0 = np.array([info["at"][n] for n in names])
    mid = 0.5 * (FIT_PERIODS[0] + FIT_PERIODS[1]) * fl.T
    F0 = np.array([pred[n] for n in names])
    Fm = fl(c0 + (mid - t0) * F0)
    return {"index": index, "predicted": pred, "simulated": sim, "at": info["at"],
            "predicted_window": dict(zip(names, Fm.tolist(), strict=True))}


@dataclass
class AngleSweep:
    """Predicted against simulated null-space drift rate over the ellipse's orientation.

    Attributes
    ----------
    angles_deg : ndarray
        The major axis's angle from the body x axis (rotor 1's arm) [deg].
    predicted, simulated : dict of ndarray
        ``{coordinate: rate per second}`` at each angle: the slow flow at the orbit the
        start reaches, and the slope of the simulation's once-per-period samples.
    predicted_window : dict of ndarray
        The slow flow at the coordinates it reaches mid-way through the fitted periods
        (what the simulated slope sees where the rate moves with the drift: the tilt).
    units : dict
        Each coordinate's unit.
    """

    scenario: str
    allocator: str
    angles_deg: np.ndarray
    predicted: dict[str, np.ndarray]
    simulated: dict[str, np.ndarray]
    units: dict[str, str]
    base_angle: float
    engine: str
    predicted_window: dict[str, np.ndarray] | None = None

    def relative_difference(self) -> dict[str, np.ndarray]:
        """``|pred - sim|`` over the coordinate's largest simulated ``|rate|`` in the sweep."""
        return {nm: np.abs(self.predicted[nm] - self.simulated[nm])
                / max(float(np.max(np.abs(self.simulated[nm]))), 1e-300)
                for nm in self.predicted}

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "allocator": self.allocator,
            "angles_deg": self.angles_deg, "predicted": self.predicted,
            "simulated": self.simulated, "predicted_window": self.predicted_window,
            "units": self.units,
            "relative_difference": self.relative_difference(),
            "base_angle_deg": self.base_angle, "engine": self.engine,
            "how": "the path turned about its start (reference.rotation) so that its major "
                   "axis makes each angle with rotor 1's arm; predicted: the slow flow at the "
                   "orbit the start reaches; simulated: slope of the once-per-period samples, "
                   "periods 4-30"})

    def plot(self, ax=None):
        """Predicted (lines) and simulated (markers) rate against the angle, one panel per
        coordinate (``ax``: one Axes per coordinate, or None for a new figure)."""
        import matplotlib.pyplot as plt  # deferred: only when a figure is drawn

        names = list(self.predicted)
        if ax is None:
            fig, ax = plt.subplots(len(names), 1, figsize=(7.0, 2.6 * len(names)),
                                   sharex=True, layout="constrained")
        axes = np.atleast_1d(ax)
        for a, nm in zip(axes, names, strict=False):
            a.axhline(0.0, color="0.7", lw=0.8)
            a.plot(self.angles_deg, self.predicted[nm], "-", label="predicted (slow flow)")
            if self.predicted_window is not None:
                a.plot(self.angles_deg, self.predicted_window[nm], "--", lw=1,
                       label="predicted, mid-window")
            a.plot(self.angles_deg, self.simulated[nm], "o", ms=4, mfc="none",
                   label="simulated (periods 4-30)")
            a.set_ylabel(f"{nm.replace('_', ' ')}\n[{self.units[nm]}/s]")
            a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        axes[-1].set_xlabel("major axis angle from rotor 1's arm [deg]")
        axes[0].set_title(f"null-space drift rate, {self.scenario} + {self.allocator}",
                          fontsize=10)
        return axes[0].figure


def ellipse_angle_sweep(scenario: str = "tiltrotor-ellipse", allocator: str = "pinv",
                        angles_deg=None, *, overrides: dict | None = None,
                        scheduler: str | None = "inprocess", workers: int | None = None
                        ) -> AngleSweep:
    """Predicted and simulated null-space drift rates over the ellipse's orientation.

    Parameters
    ----------
    scenario : str
        A 3-D scenario whose path is an ellipse in the horizontal plane.
    allocator : str
        Registered allocator name.
    angles_deg : array_like, optional
        Major-axis angles from rotor 1's arm [deg]; default ``np.linspace(0, 90, 19)``.
    overrides : dict, optional
        Further ``--set`` keys.
    scheduler, workers
        The engine (:func:`tiltalloc.analysis.sweep.execute`): ``"inprocess"`` (default:
        19 angles take ~1 s each, less than a cluster's start), ``"local"`` or an address.

    Returns
    -------
    AngleSweep

    Raises
    ------
    ConfigError
        An unknown scenario, allocator or key, or a path without a major axis.
    """
    angles = np.asarray(np.linspace(0.0, 90.0, 19) if angles_deg is None else angles_deg,
                        dtype=float).ravel()
    if not len(angles) or not np.all(np.isfinite(angles)):
        raise ConfigError(f"angles_deg {angles_deg!r}: accepted finite angles in degrees")
    sc = resolve_scenario(scenario, allocator, overrides)
    if not sc.loop.runner:
        raise ConfigError(f"scenario {sc.name!r} is planar: the angle sweep turns a 3-D path "
                          "(reference.rotation); accepted: a 3-D scenario such as "
                          "tiltrotor-ellipse")
    base = major_axis_angle(sc)
    rot0 = float(sc.data["reference"].get("rotation", 0.0))
    tasks = [(i, sc, sc.allocator_name, rot0 + float(a) - base) for i, a in enumerate(angles)]
    results: dict[int, dict] = {}

    def keep(task, res):
        results[res["index"]] = res
        return 1

    engine = execute(angle_point, tasks, keep, scheduler=scheduler, workers=workers,
                     total=len(tasks), desc="angles")
    names = list(results[0]["predicted"])
    s = _units(sc)
    return AngleSweep(sc.name, sc.allocator_name, angles,
                      {nm: np.array([results[i]["predicted"][nm] for i in range(len(tasks))])
                       for nm in names},
                      {nm: np.array([results[i]["simulated"][nm] for i in range(len(tasks))])
                       for nm in names}, s, base, str(engine),
                      {nm: np.array([results[i]["predicted_window"][nm]
                                     for i in range(len(tasks))]) for nm in names})


def _units(sc: Scenario) -> dict[str, str]:
    s = System3D(sc)
    return dict(zip(s.null_names, s.null_units, strict=True))
