"""Metrics of one simulation run and the verdict computed from them.

Every number of the ``tiltalloc compare`` table (and of the report's tables) comes from
:func:`compute_metrics`; the verdict comes from :func:`verdict`, a fixed rule over those
numbers with the thresholds below (module constants, so that a test or a user can read
them; docs/cli.md, "Reading the verdicts", explains them).

The verdict is the first rule that matches, in this order:

=============  ============================================================================
verdict        rule (T = simulated time, t_tr = start of the tail, e = position error)
=============  ============================================================================
``diverges``   the run's status is ``diverged`` (its error passed 100 times the path's
               size: :data:`tiltalloc.alloc.simulator.result.DIVERGED_FACTOR`), the
               run stopped (singular / non-finite), or e(T) > ``DIVERGE_ERROR``
               (1 m) and e grows: its mean over the second half of the tail exceeds
               (1 + ``OFFSET_TOLERANCE``) (10 %) times its mean over the first half, or
               e grows in the tail: e(T) > ``GROWTH_FACTOR`` (100) times the smallest e
               after t_tr and e(T) > ``GROWTH_FLOOR`` (1 mm)
``unrecovered`` a propeller fault (``fault.time``) after which the error never came back
               below ``RECOVERY_ERROR`` (0.1 m, or twice the error at the fault) to stay
``offset``     e(T) > ``DIVERGE_ERROR`` (1 m) but steady: neither growing (above) nor
               coming down (second-half mean below (1 - ``OFFSET_TOLERANCE``) times the
               first half's) -- a bounded tracking error, e.g. from a mass error or wind,
               that the loop (no integral action) does not remove
``saturates``  a propeller sat at a limit (omega_min, omega_max or an allocation bound)
               for at least ``SATURATE_FRACTION`` (1 %) of T
``drifts``     the thrust split at the end is far from symmetric, |delta(T)| >
               ``DRIFT_ANGLE`` (0.1 rad, about a fifth of theta = pi/6), or still moving,
               |d delta/dt| > ``DRIFT_RATE`` (1e-3 rad/s) over the last
               ``DRIFT_WINDOW`` (10 %) of the run
               or, in the 3-D loop, a null-space coordinate moved by more than
               ``DRIFT_PER_PERIOD`` (1e-5; rad, the alternating thrust relative to the
               hover w) over the last reference period of the tail (not back on a
               periodic orbit: pinv's drift on the ellipse and under the wobble)
``tracks``     none of the above: bounded error, inputs inside their limits, split held
               (after a recovered fault the split is the fault's: no drift verdict)
=============  ============================================================================

A run whose error is still coming down (e(T) > ``GROWTH_FLOOR``, the mean over the tail's
second half below (1 - ``OFFSET_TOLERANCE``) times the first half's) is not yet on the orbit:
above 1 m it is not called diverging, and at any size it is not called drifting (the split
moves with the converging error: ``tracks``, unless it saturates); its reason says "still
converging".

The tail starts at ``t_tr = min(TRANSIENT_TIME, TRANSIENT_FRACTION * T)`` (10 s, or half
of a shorter run): "RMS after the transient" is the RMS of the recorded error over
``t >= t_tr``.  The effort (omega1^2 + omega2^2, in 3-D the sum over the rotors) is given
twice: ``mean_effort``, its time average over the whole run (start-up transient included),
and ``tail_effort``, its time average over the same tail ``t >= t_tr``: what keeping up
costs once the start-up is over (two allocators that differ only during the transient
differ in the first, not in the second).  The split angle delta is the angle of the net
thrust from the mid line of the two propellers (``split`` column; 0 when omega1 = omega2,
+-theta when one propeller carries everything).

Allocation time per call is measured outside the compiled loop (which does not time its
calls): the allocator's Python ``allocate()`` is timed on ``TIMING_SAMPLES`` problems
built with :meth:`tiltalloc.alloc.ClosedLoop.problem` from states recorded along the run, after
one untimed warm-up call; each problem counts the fastest of ``TIMING_REPEATS`` calls, so
that "worst" is the hardest problem, not an operating-system hiccup.  For compiled methods
this includes the Python call overhead (a few microseconds); it ranks methods, it is not
the in-loop cost.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tiltalloc.alloc.allocators import make_allocator
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.alloc.simulator.result import RECOVERY_ERROR

__all__ = ["RunMetrics", "compute_metrics", "integral_squared_error", "verdict",
           "time_allocation", "format_table", "failed_metrics", "table_cells", "TABLE_COLUMNS",
           "VERDICTS", "TRANSIENT_TIME",
           "TRANSIENT_FRACTION", "DIVERGE_ERROR", "GROWTH_FACTOR", "GROWTH_FLOOR",
           "SATURATE_FRACTION", "DRIFT_ANGLE", "DRIFT_RATE", "DRIFT_WINDOW",
           "DRIFT_PER_PERIOD", "OFFSET_TOLERANCE", "RECOVERY_ERROR",
           "TIMING_SAMPLES", "TIMING_REPEATS", "thresholds"]

# --- verdict thresholds (see the module docstring's table) ---------------------------------
TRANSIENT_TIME = 10.0       # s: the tail starts here ...
TRANSIENT_FRACTION = 0.5    # ... or at this fraction of a shorter run
DIVERGE_ERROR = 1.0         # m: final position error above which a run diverges
GROWTH_FACTOR = 100.0       # final error / smallest tail error above which the error grows
GROWTH_FLOOR = 1e-3         # m: ... provided the final error exceeds this
OFFSET_TOLERANCE = 0.1      # relative change of the tail's mean error: growing / coming down
SATURATE_FRACTION = 0.01    # fraction of the run at a limit above which a run saturates
DRIFT_ANGLE = 0.1           # rad: |split angle| at the end above which the split drifted
DRIFT_RATE = 1e-3           # rad/s: |split rate| at the end above which it still drifts
DRIFT_WINDOW = 0.1          # fraction of the run over which the split rate is fitted
DRIFT_PER_PERIOD = 1e-5     # 3-D: normalised change of a null-space coordinate per period
TIMING_SAMPLES = 200        # problems timed per run for the allocation time per call
TIMING_REPEATS = 3          # calls per problem; the fastest counts

VERDICTS = ("tracks", "drifts", "saturates", "offset", "unrecovered", "diverges")


def thresholds() -> dict[str, float]:
    """The verdict thresholds by name (written into JSON output and the report)."""
    return {name: globals()[name] for name in (
        "TRANSIENT_TIME", "TRANSIENT_FRACTION", "DIVERGE_ERROR", "GROWTH_FACTOR",
        "GROWTH_FLOOR", "SATURATE_FRACTION", "DRIFT_ANGLE", "DRIFT_RATE", "DRIFT_WINDOW",
        "OFFSET_TOLERANCE", "RECOVERY_ERROR", "TIMING_SAMPLES")}


@dataclass
class RunMetrics:
    """The numbers of one run (one row of the comparison table).

    Times are in seconds, errors in metres, omega in rad/s, omega^2 in rad^2/s^2, angles in
    rad.  ``error`` is set (and the numbers are NaN) when the run could not be done.
    """

    scenario: str
    allocator: str
    duration: float
    status: str = "ok"
    stop_time: float | None = None
    # tracking
    rms_error: float = math.nan
    max_error: float = math.nan
    final_error: float = math.nan
    min_tail_error: float = math.nan
    tail_start: float = math.nan
    tail_start_error: float = math.nan
    early_tail_error: float = math.nan   # mean error, first half of the tail
    late_tail_error: float = math.nan    # mean error, second half of the tail
    # drift
    final_split: float = math.nan
    split_rate: float = math.nan
    final_dq: float = math.nan
    final_q1: float = math.nan
    final_q2: float = math.nan
    #: the 3-D loop: the largest change of a null-space coordinate over the last reference
    #: period inside the tail, normalised (rad; the alternating thrust relative to the hover
    #: w): :meth:`tiltalloc.alloc.tilt3d.result.Result3D.drift_per_period`; None in the
    #: planar loops (a null in sweep rows, equal to itself, where NaN would not be)
    null_drift: float | None = None
    # limits
    first_limit_time: float | None = None
    time_at_limit: float = math.nan
    min_omega: float = math.nan
    # effort: sum of the squared propeller speeds, averaged in time over the whole run and
    # over the tail (t >= tail_start, after the transient: what the loop costs to keep up)
    mean_effort: float = math.nan
    tail_effort: float = math.nan
    # a propeller fault (fault.time): None without one
    fault_time: float | None = None
    fault_recovered: bool | None = None
    recovery_time: float | None = None
    recovered_error: float | None = None
    fault_peak_error: float | None = None
    # numerics
    alloc_median_us: float = math.nan
    alloc_worst_us: float = math.nan
    steps_per_second: float = math.nan
    fallbacks: int = 0
    compiled: bool = True
    # outcome
    verdict: str = ""
    reason: str = ""
    error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict, JSON-ready through the toolkit's one sanitiser
        (:func:`tiltalloc.alloc.io.json_safe`: NaN becomes None, inf ``"inf"``)."""
        return json_safe(asdict(self))


def _tail_start(duration: float) -> float:
    return min(TRANSIENT_TIME, TRANSIENT_FRACTION * duration)


def compute_metrics(result, timing: tuple[float, float] | None = None) -> RunMetrics:
    """All table numbers of one :class:`~tiltalloc.alloc.simulator.SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
        A finished (or stopped) run.
    timing : (median, worst) in seconds, optional
        Allocation time per call from :func:`time_allocation`; NaN when not given.

    Returns
    -------
    RunMetrics
        With ``verdict`` and ``reason`` filled by :func:`verdict`.
    """
    s = result.summary()
    t = result["t"]
    err = result["err"]
    duration = float(result.n_steps * result.dt)
    t_tr = _tail_start(duration)
    tail = t >= t_tr
    if not np.any(tail):
        tail = np.zeros_like(t, dtype=bool)
        tail[-1] = True
    q1, q2 = result.q1, result.q2
    split = result.drift_series()
    win = t >= t[-1] - DRIFT_WINDOW * max(t[-1], 0.0)
    if np.count_nonzero(win) >= 3 and np.ptp(t[win]) > 0:
        rate = float(np.polyfit(t[win] - t[win][0], split[win], 1)[0])
    else:
        rate = math.nan
    with np.errstate(invalid="ignore", over="ignore"):
        effort = result.effort_series()
        mean_effort = _time_mean(effort, t)
        tail_effort = _time_mean(effort[tail], t[tail])
    tt = t[tail]
    mid = 0.5 * (tt[0] + tt[-1])
    first, second = err[tail][tt <= mid], err[tail][tt > mid]
    early = float(np.mean(first)) if first.size else math.nan
    late = float(np.mean(second)) if second.size else math.nan
    m = RunMetrics(
        early_tail_error=early, late_tail_error=late,
        fault_time=s.get("fault_time"), fault_recovered=s.get("fault_recovered"),
        recovery_time=s.get("recovery_time"), recovered_error=s.get("recovered_error"),
        fault_peak_error=s.get("fault_peak_error"),
        scenario=s["scenario"], allocator=s["allocator"], duration=duration,
        status=s["status"], stop_time=s["stop_time"],
        rms_error=float(np.sqrt(np.mean(err[tail] ** 2))),
        max_error=float(np.max(err)), final_error=float(err[-1]),
        min_tail_error=float(np.min(err[tail])), tail_start=t_tr,
        tail_start_error=float(err[np.argmax(tail)]),
        final_split=float(split[-1]), split_rate=rate,
        final_dq=float(result.imbalance_series()[-1]),
        final_q1=float(q1[-1]), final_q2=float(q2[-1]),
        first_limit_time=s["first_limit_time"], time_at_limit=float(s["time_at_limit"]),
        min_omega=_num(s["min_omega"]), mean_effort=mean_effort, tail_effort=tail_effort,
        steps_per_second=_num(s["steps_per_second"]), fallbacks=int(s["fallbacks"]),
        compiled=bool(s["compiled"]),
        extra={"drift_name": result.drift_name, "drift_labels": result.drift_labels},
    )
    per_period = getattr(result, "drift_per_period", None)
    if per_period is not None:  # the 3-D loop: the null-space coordinates once a period
        per = per_period(t_tr)
        m.extra["drift_per_period"] = per
        m.extra["drift_per_period_raw"] = per_period(t_tr, normalised=False)
        vals = [abs(v) for v in per.values() if math.isfinite(v)]
        m.null_drift = max(vals) if vals else math.nan
    if timing is not None:
        m.alloc_median_us, m.alloc_worst_us = timing[0] * 1e6, timing[1] * 1e6
    m.verdict, m.reason = verdict(m)
    return m


def _time_mean(y: np.ndarray, t: np.ndarray) -> float:
    """The time average of a recorded series (trapezoid rule; one sample: its value)."""
    if t.size < 2 or not t[-1] > t[0]:
        return float(y[-1])
    return float(np.trapezoid(y, t) / (t[-1] - t[0]))


def integral_squared_error(result) -> float:
    """ISE = integral of e(t)^2 dt over the recorded run (trapezoid rule) [m^2 s].

    The recorded rows are every step unless the run was thinned (``sim.every``); a run that
    stopped integrates up to its stop.
    """
    t, err = result["t"], result["err"]
    if t.size < 2:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.trapezoid(err ** 2, t))


def _num(x) -> float:
    """A summary number; the summary says None where a value does not exist."""
    return math.nan if x is None else float(x)


def failed_metrics(scenario: str, allocator: str, duration: float, error: str) -> RunMetrics:
    """The row of a run that raised: every number NaN, ``verdict`` ``"failed"``."""
    return RunMetrics(scenario=scenario, allocator=allocator, duration=duration,
                      status="failed", verdict="failed", reason=error, error=error)


def verdict(m: RunMetrics) -> tuple[str, str]:
    """The verdict of one run and the rule that gave it (see the module docstring).

    Parameters
    ----------
    m : RunMetrics

    Returns
    -------
    (verdict, reason) : (str, str)
        ``verdict`` is one of :data:`VERDICTS`; ``reason`` names the numbers that decided.
    """
    if m.error:
        return "failed", m.error
    if m.status == "diverged":
        return "diverges", (f"status diverged: the error passed the divergence bound at "
                            f"t = {m.stop_time:.4g} s")
    if m.status != "ok":
        return "diverges", f"run stopped ({m.status}) at t = {m.stop_time:.4g} s"
    if not math.isfinite(m.final_error):
        return "diverges", "the final error is not finite"
    if m.fault_recovered is False:
        return "unrecovered", (f"fault at t = {m.fault_time:.4g} s not recovered: error "
                               f"{m.final_error:.3g} m at the end (peak {m.fault_peak_error:.3g}"
                               f" m), never back below {RECOVERY_ERROR:g} m")
    converging = ""
    if m.final_error > DIVERGE_ERROR:
        # growth from the tail's two half means; a record without them (a hand-made
        # RunMetrics) compares the final error with the error at the start of the tail
        early, late = m.early_tail_error, m.late_tail_error
        if not (math.isfinite(early) and math.isfinite(late)):
            early, late = m.tail_start_error, m.final_error
        if late > (1.0 + OFFSET_TOLERANCE) * early:
            return "diverges", (f"final error {m.final_error:.3g} m > {DIVERGE_ERROR:g} m "
                                f"and growing: mean {late:.3g} m over the tail's second half "
                                f"vs {early:.3g} m over its first")
        if late >= (1.0 - OFFSET_TOLERANCE) * early:
            return "offset", (f"steady error {m.final_error:.3g} m > {DIVERGE_ERROR:g} m, "
                              f"not growing (tail halves {early:.3g} m, {late:.3g} m)")
        converging = (f"; still converging: error {m.final_error:.3g} m, down from "
                      f"{m.tail_start_error:.3g} m at t = {m.tail_start:g} s")
    if m.final_error > GROWTH_FLOOR and m.final_error > GROWTH_FACTOR * m.min_tail_error:
        return "diverges", (f"error grows: final {m.final_error:.3g} m > {GROWTH_FACTOR:g} x "
                            f"tail minimum {m.min_tail_error:.3g} m")
    if m.time_at_limit >= SATURATE_FRACTION * m.duration:
        return "saturates", (f"at a limit for {m.time_at_limit:.4g} s "
                             f"({100 * m.time_at_limit / m.duration:.3g} % of the run)"
                             + converging)
    if not converging and m.final_error > GROWTH_FLOOR:
        # below 1 m too: an error still coming down is a transient, not yet the orbit
        early, late = m.early_tail_error, m.late_tail_error
        if math.isfinite(early) and math.isfinite(late) and late < (1.0 - OFFSET_TOLERANCE) \
                * early:
            converging = (f"; still converging: error {m.final_error:.3g} m, tail mean "
                          f"{late:.3g} m after {early:.3g} m")
    if m.fault_time is not None:  # recovered; the split is the fault's, not a drift
        return "tracks", (f"recovered from the fault at t = {m.fault_time:.4g} s in "
                          f"{m.recovery_time:.3g} s (peak error {m.fault_peak_error:.3g} m), "
                          f"then RMS error {m.recovered_error:.2g} m" + converging)
    what = m.extra.get("drift_name", "split angle")
    if converging:
        # the split moves with the converging error: a drift is judged on the orbit only
        return "tracks", (f"split {m.final_split:+.2g} rad, rate {m.split_rate:+.2g} rad/s, "
                          "not judged as drift before the error settles" + converging)
    if abs(m.final_split) > DRIFT_ANGLE:
        return "drifts", (f"{what} {m.final_split:+.3g} rad, |.| > {DRIFT_ANGLE:g} rad"
                          + converging)
    if math.isfinite(m.split_rate) and abs(m.split_rate) > DRIFT_RATE:
        return "drifts", (f"{what} rate {m.split_rate:+.2e} rad/s, |.| > "
                          f"{DRIFT_RATE:g} rad/s" + converging)
    if m.null_drift is not None and m.null_drift > DRIFT_PER_PERIOD:  # NaN: not measured
        per = m.extra.get("drift_per_period", {})
        name = max(per, key=lambda k: abs(per[k]) if math.isfinite(per[k]) else -1.0) \
            if per else "a null-space coordinate"
        unit = " (relative to the hover w)" if name == "alternating_thrust" else ""
        return "drifts", (f"{name.replace('_', ' ')} moved {per.get(name, m.null_drift):+.2e}"
                          f"{unit} over the last period, |.| > {DRIFT_PER_PERIOD:g}"
                          + converging)
    return "tracks", (f"final error {m.final_error:.2g} m, split {m.final_split:+.2g} rad, "
                      f"at a limit {m.time_at_limit:.3g} s" + converging)


def time_allocation(result, n_samples: int = TIMING_SAMPLES, seed: int = 0,
                    allocator=None) -> tuple[float, float]:
    """Median and worst wall time of one ``allocate()`` call on states of a run.

    Parameters
    ----------
    result : SimulationResult
        The run whose recorded states are sampled.
    n_samples : int
        Number of problems timed (rows drawn without replacement, fixed seed).
    seed : int
        Seed of the row choice.
    allocator : Allocator, optional
        The instance to time; default a fresh one built from the result's scenario.

    Returns
    -------
    (median, worst) : (float, float)
        Seconds per call.
    """
    sc = result.scenario
    loop = sc.loop
    if loop.runner:  # a 3-D run's rows do not hold its whole state (no body rate)
        return math.nan, math.nan
    if allocator is None:
        allocator = make_allocator(result.allocator, loop=loop.name, **sc.allocator_options())
    allocator.reset()
    cl = ClosedLoop(sc, allocator)
    states = np.column_stack([result[c] for c in sc.state_names])
    t = result["t"]
    ok = np.all(np.isfinite(states), axis=1)
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(rows, size=min(n_samples, rows.size), replace=False))
    problems = [cl.problem(float(t[i]), np.ascontiguousarray(states[i]), measured=True)
                for i in pick]
    allocator.allocate(problems[0])  # warm-up (compilation, caches)
    times = np.full(len(problems), np.inf)
    clock = time.perf_counter
    for _ in range(TIMING_REPEATS):  # best of a few calls per problem: OS jitter out
        for k, prob in enumerate(problems):
            t0 = clock()
            allocator.allocate(prob)
            times[k] = min(times[k], clock() - t0)
    return float(np.median(times)), float(np.max(times))


# --- the table ----------------------------------------------------------------------------

def _g(v: float | None, digits: int = 3) -> str:
    if v is None:
        return "never"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}"


def _time(v: float | None) -> str:
    return "never" if v is None else f"{v:.4g}"


#: (group, header, unit, key, formatter) of each column, shared by terminal and PDF tables;
#: ``timing`` marks the wall-clock columns a deterministic report leaves out.
TABLE_COLUMNS: tuple[tuple[str, str, str, str, Any, bool], ...] = (
    ("tracking", "RMS tail", "m", "rms_error", _g, False),
    ("tracking", "max", "m", "max_error", _g, False),
    ("tracking", "final", "m", "final_error", _g, False),
    ("drift", "split end", "rad", "final_split", lambda v: _g(v, 3), False),
    ("drift", "split rate", "rad/s", "split_rate", lambda v: _g(v, 2), False),
    ("drift", "|ω1²-ω2²|", "rad²/s²", "final_dq", lambda v: _g(v, 4), False),
    ("limits", "first hit", "s", "first_limit_time", _time, False),
    ("limits", "at limit", "s", "time_at_limit", _g, False),
    ("limits", "min ω", "rad/s", "min_omega", lambda v: _g(v, 4), False),
    ("effort", "mean ω1²+ω2²", "rad²/s²", "mean_effort", lambda v: _g(v, 4), False),
    ("effort", "tail mean", "rad²/s²", "tail_effort", lambda v: _g(v, 4), False),
    ("numerics", "alloc med", "us", "alloc_median_us", lambda v: _g(v, 2), True),
    ("numerics", "alloc worst", "us", "alloc_worst_us", lambda v: _g(v, 2), True),
    ("numerics", "speed", "M steps/s", "steps_per_second",
     lambda v: "-" if not math.isfinite(v) else f"{v / 1e6:.3g}", True),
    ("numerics", "fallbacks", "", "fallbacks", lambda v: str(v), False),
    ("", "verdict", "", "verdict", str, False),
)


#: columns added before the verdict when a row of the table has a propeller fault
FAULT_COLUMNS: tuple[tuple[str, str, str, str, Any, bool], ...] = (
    ("fault", "peak", "m", "fault_peak_error", _g, False),
    ("fault", "recovery", "s", "recovery_time", _time, False),
    ("fault", "after", "m", "recovered_error", _g, False),
)


#: the 3-D loop's column: the null-space coordinates' largest change over the last period
NULL_COLUMNS: tuple[tuple[str, str, str, str, Any, bool], ...] = (
    ("drift", "null/period", "", "null_drift", lambda v: _g(v, 2), False),
)


def table_cells(rows: list[RunMetrics], timings: bool = True
                ) -> tuple[list[str], list[str], list[list[str]]]:
    """Group header, column headers (with units) and formatted cells of a table."""
    cols = [c for c in TABLE_COLUMNS if timings or not c[5]]
    if any(r.fault_time is not None for r in rows):
        cols = cols[:-1] + list(FAULT_COLUMNS) + cols[-1:]
    if any("drift_per_period" in r.extra for r in rows):  # the 3-D loop
        at = next(i for i, c in enumerate(cols) if c[3] == "final_dq") + 1
        cols = cols[:at] + list(NULL_COLUMNS) + cols[at:]
    groups = [c[0] for c in cols]
    labels = {r.extra.get("drift_labels") for r in rows if r.extra.get("drift_labels")}
    drift, imbalance, effort = (labels.pop() if len(labels) == 1
                                else ("split", "|ω1²-ω2²|", "mean ω1²+ω2²"))
    names = {"final_split": f"{drift} end", "split_rate": f"{drift} rate",
             "final_dq": imbalance, "mean_effort": effort}  # the 3-D loop's own coordinates
    heads = [names.get(c[3], c[1]) + (f" [{c[2]}]" if c[2] else "") for c in cols]
    cells = []
    for r in rows:
        d = asdict(r)
        line = []
        for c in cols:
            if r.error and c[3] != "verdict":
                line.append("-")
            else:
                line.append(c[4](d[c[3]]))
        cells.append(line)
    return groups, heads, cells


def format_table(rows: list[RunMetrics], timings: bool = True, title: str = "") -> str:
    """The comparison table as monospace text (what ``tiltalloc compare`` prints).

    Parameters
    ----------
    rows : list of RunMetrics
    timings : bool
        Include the wall-clock columns (allocation time, steps/s).
    title : str
        A first line.

    Returns
    -------
    str
    """
    groups, heads, cells = table_cells(rows, timings)
    names = ["allocator"] + [r.allocator for r in rows]
    # split each header in two lines: name / unit
    h1 = [h.split(" [")[0] for h in heads]
    h2 = [("[" + h.split(" [")[1]) if " [" in h else "" for h in heads]
    width = [max(len(a), len(b), *(len(c[i]) for c in cells)) for i, (a, b) in
             enumerate(zip(h1, h2, strict=True))]
    wn = max(len(n) for n in names)
    out = [title] if title else []
    # group line: each group's label centred over its columns
    line = " " * wn
    i = 0
    while i < len(groups):
        j = i
        while j < len(groups) and groups[j] == groups[i]:
            j += 1
        span = sum(width[i:j]) + 2 * (j - i)
        label = groups[i]
        line += "  " + (f" {label} ".center(span - 2, "-") if label else " " * (span - 2))
        i = j
    out.append(line.rstrip())
    out.append(" " * wn + "".join(f"  {h:>{w}}" for h, w in zip(h1, width, strict=True)))
    out.append(" " * wn + "".join(f"  {h:>{w}}" for h, w in zip(h2, width, strict=True)))
    for r, c in zip(rows, cells, strict=True):
        out.append(f"{r.allocator:<{wn}}" + "".join(f"  {v:>{w}}" for v, w in
                                                     zip(c, width, strict=True)))
    out.append("verdicts:")
    for r in rows:
        out.append(f"  {r.allocator:<{wn}}  {r.verdict}: {r.reason}")
    return "\n".join(out)
