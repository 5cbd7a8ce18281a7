"""The result of one run: its time series, how it ended, and what happened on the way."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SimulationError
from ..io import atomic_writer, json_safe, write_text
from ..plotting import plot_result
from ..scenario import Scenario
from ..status import Status

__all__ = ["SimulationResult", "RECOVERY_ERROR", "fault_summary", "none_for_missing",
           "DIVERGED_FACTOR", "DIVERGED_FLOOR", "NEAR_ZERO_SPEED", "divergence", "run_outcome"]

#: m: a fault counts as recovered once the position error is back below this (or below twice
#: the error at the fault, if that is larger) and stays there to the end of the run
RECOVERY_ERROR = 0.1

# A run *diverged* (status DIVERGED, not ok) once its position error passes
#   bound = max(DIVERGED_FLOOR, DIVERGED_FACTOR * size),
# size = the larger of the reference's largest distance from its start over the run and the
# position error at the start: the scale of the problem the loop was given.  The built-in
# scenarios' worst transients stay below 2 size (18 m on the 10-m circle, bound 2000 m); an
# error of a hundred times the path is no tracking at all, whatever happens after.
DIVERGED_FACTOR = 100.0
#: m: the bound's least value (a path of a few millimetres still allows 100 m)
DIVERGED_FLOOR = 100.0
#: rad/s: a propeller slower than this is "near zero speed" in a singular stop's message
NEAR_ZERO_SPEED = 1.0

_WHY = {
    Status.NONFINITE: "the state or the virtual command became non-finite",
    Status.INTERRUPTED: "interrupted by the user",
}


def divergence(columns: tuple[str, ...], data: np.ndarray) -> tuple[float, float] | None:
    """``(time, bound)`` of the first recorded row whose error passes the divergence bound
    (see :data:`DIVERGED_FACTOR`), or None."""
    if len(data) == 0 or "err" not in columns:
        return None
    err = data[:, columns.index("err")]
    refs = [columns.index(c) for c in columns if c.endswith("_ref")]
    size = float(err[0])
    if refs:
        r = data[:, refs]
        size = max(size, float(np.max(np.linalg.norm(r - r[0], axis=1))))
    bound = max(DIVERGED_FLOOR, DIVERGED_FACTOR * size)
    over = np.flatnonzero(~(err <= bound))
    if not over.size:
        return None
    return float(data[over[0], columns.index("t")]), bound


def _singular_why(columns: tuple[str, ...], data: np.ndarray) -> str:
    """Why B is singular, from the speeds of the last row: "near zero speed" only where
    they are."""
    text = "the effectiveness B became singular (B B^T not invertible"
    if len(data) == 0 or "omega1" not in columns or "omega2" not in columns:
        return text + ")"
    w = [float(data[-1, columns.index(c)]) for c in ("omega1", "omega2")]
    near = [i + 1 for i, v in enumerate(w) if abs(v) < NEAR_ZERO_SPEED]
    at = f"omega = ({w[0]:.4g}, {w[1]:.4g}) rad/s"
    if len(near) == 2:
        return f"{text}: both propellers near zero speed, {at})"
    if near:
        return f"{text}: propeller {near[0]} near zero speed, {at})"
    return f"{text} at {at}: ill-conditioned, not a stopped propeller)"


def run_outcome(stop: Status, stop_time: float, columns: tuple[str, ...], data: np.ndarray,
                dropped: int) -> tuple[Status, float | None, str]:
    """How a run ended: ``(status, stop_time, message)`` from the simulator's stop code and
    the rows kept.  A run whose error passed the divergence bound is DIVERGED (at the time
    it passed it), whatever stopped it later; the message says both."""
    message = ""
    if stop != Status.OK:
        why = _singular_why(columns, data) if stop == Status.SINGULAR else _WHY[stop]
        message = (f"run stopped at t = {stop_time:.4g} s: {why}; kept {len(data)} rows up "
                   "to there" + (f" ({dropped} row(s) with non-finite values left out)"
                                  if dropped else ""))
    else:
        stop_time = None
    hit = divergence(columns, data) if stop != Status.INTERRUPTED else None
    if hit is not None:
        t_div, bound = hit
        message = "; ".join(filter(None, [
            f"the loop diverged: the position error passed {bound:.3g} m ({DIVERGED_FACTOR:g} "
            f"x the path's size, at least {DIVERGED_FLOOR:g} m) at t = {t_div:.4g} s", message]))
        return Status.DIVERGED, t_div, message
    return stop, stop_time, message


def none_for_missing(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary with every non-finite float as None (a value that does not exist is None in
    the files, never nan or inf)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in summary.items()}


def fault_summary(t: np.ndarray, err: np.ndarray, fault_time: float, stopped: bool
                  ) -> dict[str, Any]:
    """Recovery from a fault at ``fault_time``: whether and when the error came back, and the
    error after it.

    Returns the keys ``fault_time``, ``fault_recovered`` (bool), ``recovery_time`` (s after
    the fault, None if not recovered), ``recovered_error`` (RMS error from then to the end,
    m), ``fault_peak_error`` (largest error after the fault, m).  All None when the run
    ended before the fault.
    """
    out: dict[str, Any] = {"fault_time": None, "fault_recovered": None, "recovery_time": None,
                           "recovered_error": None, "fault_peak_error": None}
    if not math.isfinite(fault_time) or len(t) == 0 or t[-1] < fault_time:
        return out
    after = t >= fault_time
    i0 = int(np.argmax(after))
    level = max(RECOVERY_ERROR, 2.0 * float(err[max(i0 - 1, 0)]))
    out["fault_time"] = float(fault_time)
    out["fault_peak_error"] = float(np.max(err[after]))
    above = np.flatnonzero(after & (err > level))
    if stopped or (len(above) and above[-1] == len(t) - 1):
        out["fault_recovered"] = False
        return out
    j = i0 if not len(above) else int(above[-1]) + 1
    out["fault_recovered"] = True
    out["recovery_time"] = float(t[j] - fault_time)
    out["recovered_error"] = float(np.sqrt(np.mean(err[j:] ** 2)))
    return out


@dataclass
class SimulationResult:
    """Time series of one run and what happened in it.

    ``data`` holds one row per recorded step with the columns ``columns`` (design section 9
    order, then the loop's inputs and extras, ``split`` -- the angle of the net thrust from
    the mid line -- and the allocation ``status`` code).  ``status`` is how the run ended, a
    :class:`~tiltalloc.alloc.status.Status`: ``OK``, ``SINGULAR``, ``NONFINITE``,
    ``INTERRUPTED`` or ``DIVERGED`` (:func:`run_outcome`; it compares equal to its label,
    ``res.status == "ok"``); on a stop,
    ``stop_time`` and ``message`` say when and why, and ``data`` keeps every row up to then.
    """

    scenario: Scenario
    allocator: str
    columns: tuple[str, ...]
    data: np.ndarray
    dt: float
    every: int
    n_steps: int
    steps_done: int
    wall_time: float
    status: Status = Status.OK
    stop_time: float | None = None
    message: str = ""
    counters: dict[str, Any] = field(default_factory=dict)
    compiled: bool = True

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r}; columns: {', '.join(self.columns)}") from None

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    @property
    def steps_per_second(self) -> float:
        return self.steps_done / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def q1(self) -> np.ndarray:
        return self["omega1"] ** 2

    @property
    def q2(self) -> np.ndarray:
        return self["omega2"] ** 2

    #: what :meth:`drift_series` measures (the verdicts name it)
    drift_name = "split angle"

    def drift_series(self) -> np.ndarray:
        """The coordinate whose slow motion is the state drift: the split angle [rad]."""
        return self["split"]

    #: the comparison table's names of :meth:`drift_series`, :meth:`imbalance_series` and
    #: :meth:`effort_series`
    drift_labels = ("split", "|ω1²-ω2²|", "mean ω1²+ω2²")

    def imbalance_series(self) -> np.ndarray:
        """The thrust imbalance |omega1^2 - omega2^2| [rad^2/s^2]."""
        return np.abs(self.q1 - self.q2)

    def effort_series(self) -> np.ndarray:
        """The thrust effort: the sum of the squared propeller speeds [rad^2/s^2]."""
        return self.q1 + self.q2

    def raise_for_status(self) -> SimulationResult:
        if not self.ok:
            raise SimulationError(self.message, self)
        return self

    def summary(self) -> dict[str, Any]:
        """The headline numbers of the run (what ``tiltalloc simulate`` prints).

        A value that does not exist (a run stopped before its first row, an omega^2 that
        overflows) is ``None``, never nan or inf.
        """
        with np.errstate(all="ignore"):
            return self._summary()

    def _summary(self) -> dict[str, Any]:
        c = self.counters
        if len(self.data) == 0:
            col = {name: math.nan for name in self.columns}
            max_err, min_w = math.nan, math.nan
        else:
            col = {name: float(v) for name, v in zip(self.columns, self.data[-1], strict=True)}
            max_err = float(np.max(self["err"]))
            min_w = float(min(np.min(self["omega1"]), np.min(self["omega2"])))
        q1, q2 = col["omega1"] ** 2, col["omega2"] ** 2
        ratio = abs(q1 - q2) / (q1 + q2) if q1 + q2 > 0 else 0.0
        out = {
            "scenario": self.scenario.name,
            "loop": self.scenario.loop.name,
            "allocator": self.allocator,
            "status": Status(self.status).label,
            "stop_time": self.stop_time,
            "message": self.message,
            "t_end": float(col["t"]),
            "final_error": float(col["err"]),
            "max_error": max_err,
            "final_q1": float(q1),
            "final_q2": float(q2),
            "final_split_ratio": float(ratio),
            "final_split_angle": float(col["split"]),
            "min_omega": c["min_omega"] if c.get("min_omega") is not None else min_w,
            "time_at_limit": c.get("time_at_limit", 0.0),
            "first_limit_time": c.get("first_limit_time"),
            "allocations": c.get("allocations", 0),
            "fallbacks": c.get("fallbacks", 0),
            "first_fallback_time": c.get("first_fallback_time"),
            "at_bound": c.get("at_bound", 0),
            "steps": self.steps_done,
            "wall_time": self.wall_time,
            "steps_per_second": self.steps_per_second,
            "compiled": self.compiled,
            **fault_summary(self["t"], self["err"], self.scenario.get("fault.time"),
                            self.status != Status.OK),
        }
        return none_for_missing(out)

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series as CSV (atomically; ``-`` writes to standard output)."""
        with atomic_writer(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self.data:
                w.writerow([repr(float(v)) if i else f"{v:.10g}" for i, v in enumerate(row)])
        return Path(path)

    def to_json(self, path: str | Path | None = None, series: bool = True) -> dict[str, Any]:
        out = {"summary": self.summary(), "parameters": self.scenario.flat(),
               "overrides": self.scenario.overrides, "columns": list(self.columns)}
        if series:
            out["data"] = {c: self.data[:, i].tolist() for i, c in enumerate(self.columns)}
        out = json_safe(out)
        if path is not None:
            write_text(path, json.dumps(out, indent=1, allow_nan=False) + "\n")
        return out

    def plot(self, fig=None):
        """Trajectory, error, omega^2 and thrust direction (the paper's Fig. 7-10)."""
        return plot_result(self, fig=fig)
