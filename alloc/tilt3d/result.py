"""The result of a 3-D run: the planar result's series and files, a 3-D summary and plot."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..simulator.result import SimulationResult, none_for_missing
from ..status import Status
from .gait import gait_rows
from .geometry import Geometry

__all__ = ["Result3D", "null_space_coordinates"]


def null_space_coordinates(w: np.ndarray, alpha: np.ndarray) -> dict[str, np.ndarray]:
    """The tilt-rotor's null-space coordinates at hover: alternating tilt
    (a1 - a2 + a3 - a4)/4 and alternating thrust (w1 - w2 + w3 - w4)/4 (w = omega^2),
    along the last axis."""
    sign = np.array([1.0, -1.0, 1.0, -1.0])
    return {"alternating_tilt": alpha @ sign / 4.0, "alternating_thrust": w @ sign / 4.0}


@dataclass
class Result3D(SimulationResult):
    """A run of the 3-D loop (columns: :func:`tiltalloc.alloc.tilt3d.loop.columns`)."""

    final_state: np.ndarray | None = None
    geometry: Geometry | None = None

    @property
    def n_rotors(self) -> int:
        return sum(c.startswith("omega") for c in self.columns)

    @property
    def n_tilts(self) -> int:
        return sum(c.startswith("alpha") for c in self.columns)

    def omegas(self) -> np.ndarray:
        """(rows, rotors) propeller speeds [rad/s], signed."""
        return np.column_stack([self[f"omega{i + 1}"] for i in range(self.n_rotors)])

    def tilts(self) -> np.ndarray:
        return np.column_stack([self[f"alpha{i + 1}"] for i in range(self.n_tilts)]) \
            if self.n_tilts else np.zeros((len(self.data), 0))

    drift_name = "alternating tilt"

    def drift_series(self) -> np.ndarray:
        """The alternating tilt (a1 - a2 + a3 - a4)/4 [rad] of a 4-tilt vehicle (its
        null-space coordinate at hover that pinv leaves free); zeros for other geometries."""
        if self.n_tilts != 4:
            return np.zeros(len(self.data))
        return null_space_coordinates(np.zeros((len(self.data), 4)),
                                      self.tilts())["alternating_tilt"]

    drift_labels = ("alt. tilt", "|alt. thrust|", "mean Σω²")

    def imbalance_series(self) -> np.ndarray:
        """|alternating thrust| (w1 - w2 + w3 - w4)/4 [rad^2/s^2] of a 4-rotor vehicle."""
        if self.n_rotors != 4:
            return np.zeros(len(self.data))
        w = self.omegas() ** 2
        return np.abs(null_space_coordinates(w, np.zeros_like(w))["alternating_thrust"])

    def effort_series(self) -> np.ndarray:
        return np.sum(self.omegas() ** 2, axis=1)

    def null_space_series(self) -> dict[str, np.ndarray]:
        """The gait's null-space coordinates of the actuator state along the run
        (:func:`tiltalloc.alloc.tilt3d.gait.gait_rows`: the alternating tilt and thrust of a
        vehicle with 4 tilting rotors, else its scaled null-space basis at hover)."""
        C, names = gait_rows(self.geometry)
        om = self.omegas()
        x = np.concatenate([om * np.abs(om), self.tilts()], axis=1)
        c = x @ C.T
        return {nm: c[:, i] for i, nm in enumerate(names)}

    def drift_per_period(self, t_from: float = 0.0, normalised: bool = True
                         ) -> dict[str, float]:
        """Each null-space coordinate's change over the run's last reference period;
        ``normalised``: the alternating thrust divided by the mean hover w (a relative
        change), the others as they are (rad; the scaled basis coordinates are in hover
        units already).  NaN when that period starts before ``t_from`` (the transient) or
        the run is shorter than a period."""
        period = float(self.scenario.data["reference"]["period"])
        t = self.t
        ser = self.null_space_series()
        if len(t) < 2 or t[-1] - period < max(t_from, t[0]):
            return {nm: math.nan for nm in ser}
        wh = float(np.mean(np.abs(self.geometry.hover_or_ones())))
        out = {}
        for nm, c in ser.items():
            d = float(c[-1] - np.interp(t[-1] - period, t, c))
            out[nm] = d / wh if normalised and nm == "alternating_thrust" else d
        return out

    def _summary(self) -> dict[str, Any]:
        c = self.counters
        empty = len(self.data) == 0
        last = dict(zip(self.columns, self.data[-1], strict=True)) if not empty else {}
        om = self.omegas() if not empty else np.zeros((0, self.n_rotors))
        fin_w = [float(last[f"omega{i + 1}"]) for i in range(self.n_rotors)] if last else []
        fin_a = [float(last[f"alpha{i + 1}"]) for i in range(self.n_tilts)] if last else []
        out: dict[str, Any] = {
            "scenario": self.scenario.name,
            "loop": self.scenario.loop.name,
            "allocator": self.allocator,
            "status": Status(self.status).label,
            "stop_time": self.stop_time,
            "message": self.message,
            "t_end": float(last["t"]) if last else None,
            "final_error": float(last["err"]) if last else None,
            "max_error": float(np.max(self["err"])) if not empty else None,
            "final_attitude_error": float(last["att_err"]) if last else None,
            "max_attitude_error": float(np.max(self["att_err"])) if not empty else None,
            "final_actuator": {"omega": fin_w, "alpha": fin_a,
                               "w": [math.copysign(v * v, v) for v in fin_w]},
            # design section 9's summary keys: omega1^2, omega2^2 (the first two rotors')
            "final_q1": fin_w[0] ** 2 if fin_w else None,
            "final_q2": fin_w[1] ** 2 if len(fin_w) > 1 else None,
            "min_omega": c.get("min_omega"),
            "max_omega": float(np.max(om)) if om.size else None,
            "max_tilt": float(np.max(np.abs(self.tilts()))) if self.n_tilts and not empty
            else None,
            "time_at_limit": c.get("time_at_limit", 0.0),
            "first_limit_time": c.get("first_limit_time"),
            "allocations": c.get("allocations", 0),
            "fallbacks": c.get("fallbacks", 0),
            "first_fallback_time": c.get("first_fallback_time"),
            "at_bound": c.get("at_bound", 0),
            "integrator": c.get("method", "ode3"),
            "accepted_steps": c.get("accepted_steps", 0),
            "rejected_steps": c.get("rejected_steps", 0),
            "steps": self.steps_done,
            "wall_time": self.wall_time,
            "steps_per_second": self.steps_per_second,
            "compiled": self.compiled,
        }
        if fin_w and len(fin_w) == 4 and len(fin_a) == 4:
            ns = null_space_coordinates(np.array(out["final_actuator"]["w"]), np.array(fin_a))
            out["final_null_space"] = {k: float(v) for k, v in ns.items()}
        return none_for_missing(out)

    def summary_lines(self) -> list[str]:
        """What ``tiltalloc simulate`` prints for a 3-D run."""
        s = self.summary()

        def f(x, fmt):
            return "-" if x is None else format(x, fmt)

        act = s["final_actuator"]
        lines = [
            f"  final error     {f(s['final_error'], '.3e')} m   (max {f(s['max_error'], '.3g')}"
            " m)",
            f"  attitude error  {f(s['final_attitude_error'], '.3e')} rad   (max "
            f"{f(s['max_attitude_error'], '.3g')} rad)",
            "  omega final     " + ", ".join(f"{v:.6g}" for v in act["omega"]) + " rad/s",
            "  alpha final     " + ", ".join(f"{v:+.4g}" for v in act["alpha"]) + " rad",
            f"  omega range     {f(s['min_omega'], '.5g')} .. {f(s['max_omega'], '.5g')} rad/s"
            f"   at a limit {f(s['time_at_limit'], '.4g')} s",
            f"  allocations     {s['allocations']} ({s['fallbacks']} fallbacks, "
            f"{s['at_bound']} at a bound); {s['integrator']}"
            + (f", {s['accepted_steps']} steps ({s['rejected_steps']} rejected)"
               if s["integrator"] in ("adaptive", "stiff") else ""),
        ]
        return lines

    def plot(self, fig=None):
        """Position and reference, errors, propeller speeds and tilts against time."""
        import matplotlib.pyplot as plt  # deferred: the figure stack is slow to import

        if fig is None:
            fig = plt.figure(figsize=(11, 8))
        ax = fig.subplots(2, 2)
        t = self.t
        for c in "xyz":
            ax[0, 0].plot(t, self[c], label=c)
            ax[0, 0].plot(t, self[f"{c}_ref"], "--", lw=0.8, color="0.5")
        ax[0, 0].set(ylabel="position [m]", title="position (dashed: reference)")
        ax[0, 0].legend(loc="upper right", fontsize=8)
        ax[0, 1].semilogy(t, np.maximum(self["err"], 1e-16), label="position [m]")
        ax[0, 1].semilogy(t, np.maximum(self["att_err"], 1e-16), label="attitude [rad]")
        ax[0, 1].set(title="tracking errors")
        ax[0, 1].legend(loc="upper right", fontsize=8)
        om = self.omegas()
        for i in range(om.shape[1]):
            ax[1, 0].plot(t, om[:, i], label=f"omega{i + 1}")
        ax[1, 0].set(xlabel="t [s]", ylabel="rad/s", title="propeller speeds")
        al = self.tilts()
        for i in range(al.shape[1]):
            ax[1, 1].plot(t, al[:, i], label=f"alpha{i + 1}")
        ax[1, 1].set(xlabel="t [s]", ylabel="rad", title="tilt angles")
        for a in (ax[1, 0], ax[1, 1]):
            if a.lines:
                a.legend(loc="upper right", fontsize=8, ncol=2)
        fig.suptitle(f"{self.scenario.name} + {self.allocator}")
        fig.tight_layout()
        return fig
