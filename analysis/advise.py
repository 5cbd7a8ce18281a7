"""``tiltalloc advise SCENARIO``: which allocator to use on a scenario, and is its loop stable.

Every applicable allocator (the registry's for the scenario's loop, without the library
backends of ``qp``, which solve ``qp``'s problem through other solvers) is run from a small
set of starts and analysed on its periodic orbit; the answer is a table ranked by what a user
asks first:

1. **tracks**: the share of the starts whose run gets the verdict ``tracks``
   (:func:`tiltalloc.analysis.metrics.verdict`).  The starts are the scenario's own and
   ``starts - 1`` more with ``initial.position`` moved by ``offset`` metres (default 1 m) in
   evenly spaced directions of the x-y plane, everything else the scenario's;
2. **stable on the orbit**: the Floquet analysis of the orbit with its margins
   (:func:`tiltalloc.analysis.floquet_margins.floquet_with_margins`, without its whole-input
   gain scan), and whether the scenario's own delay and motor lag lie inside the margins
   (each margin is computed with the other effects off: a statement about each alone);
3. **tail effort**: the time mean of omega1^2 + omega2^2 (3-D: the sum over the rotors) over
   the tail ``t >= min(10 s, T / 2)`` of the run from the scenario's own start (after the
   start-up transient; :mod:`tiltalloc.analysis.metrics`), lowest first.

The drift per period is the split angle's fitted rate over the last 10 % of that run times
the reference's period (3-D: the largest normalised change of a null-space coordinate over
the last period); "at a limit" is the time that run spent with a propeller at a limit.  The
verdict column is that run's verdict and the rule that gave it.

Runs and analyses go to the engine as tasks (:func:`tiltalloc.alloc.engine.execute`: Dask
workers, or this process when the work is small), one task per allocator's runs and one per
allocator's orbit analysis, with a progress bar.
"""

from __future__ import annotations

import json
import math
import signal
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tiltalloc.alloc import engine as E
from tiltalloc.alloc.allocators import available_allocators, make_allocator
from tiltalloc.alloc.allocators.base import library_backends
from tiltalloc.alloc.errors import ConfigError, shorten
from tiltalloc.alloc.io import check_output_path, json_safe, write_text
from tiltalloc.alloc.scenario import load_scenario

from . import metrics as M
from .compare import STEP_SECONDS, RunSpec, _run_one, _warm, check_allocators

__all__ = ["Advice", "AdviceRow", "advise", "applicable_allocators", "start_offsets",
           "stability", "stabilities", "stability_task", "run_cli", "STARTS", "DURATION",
           "OFFSET", "BUDGET", "EFFORT_TIE"]

STARTS = 8        # the scenario's own start and 7 with the position moved
DURATION = 20.0   # s per run: a transient of 10 s (the tail's start) and 10 s of tail
OFFSET = 1.0      # m: how far the other starts' position is moved
BUDGET = 200.0    # s of CPU each orbit analysis may take (the ellipse with lag: ~100)


def applicable_allocators(scenario) -> list[str]:
    """The allocators ``advise`` runs on a scenario: those registered for its loop that
    build with its options, less the library backends (``qp-osqp``, ``qp-cvxpy``, ...:
    ``qp``'s own problem through another solver, a reference rather than a choice)."""
    sc = load_scenario(scenario)
    lib = library_backends()
    out = []
    for name in available_allocators(sc.loop.name):
        if name in lib:
            continue
        try:
            make_allocator(name, loop=sc.loop.name, **sc.allocator_options())
        except ConfigError:
            continue
        out.append(name)
    return out


def start_offsets(scenario, starts: int = STARTS, offset: float = OFFSET) -> list[list[float]]:
    """``initial.position`` of each start: the scenario's own first, then ``starts - 1``
    moved by ``offset`` m in evenly spaced directions of the x-y plane (z unchanged)."""
    sc = load_scenario(scenario)
    p0 = [float(v) for v in sc.get("initial.position")]
    out = [p0]
    n = int(starts) - 1
    for k in range(n):
        a = 2.0 * math.pi * k / n
        p = list(p0)
        p[0] += offset * math.cos(a)
        p[1] += offset * math.sin(a)
        out.append(p)
    return out


@dataclass
class AdviceRow:
    """One allocator's line of the answer."""

    allocator: str
    starts: int
    tracking_starts: int
    start_verdicts: list[str]
    own: M.RunMetrics
    drift_per_period: float
    stability: dict[str, Any] = field(default_factory=dict)
    rank: int = 0

    @property
    def tracks_share(self) -> float:
        return self.tracking_starts / self.starts if self.starts else 0.0

    @property
    def stable(self) -> bool | None:
        """Stable on the orbit with the scenario's delay and lag inside the margins (None:
        not analysed, or the analysis failed)."""
        return self.stability.get("stable")

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "rank": self.rank, "allocator": self.allocator, "starts": self.starts,
            "tracking_starts": self.tracking_starts, "tracks_share": self.tracks_share,
            "start_verdicts": self.start_verdicts,
            "tail_effort": self.own.tail_effort, "mean_effort": self.own.mean_effort,
            "drift_per_period": self.drift_per_period,
            "time_at_limit": self.own.time_at_limit, "min_omega": self.own.min_omega,
            "final_error": self.own.final_error, "rms_tail_error": self.own.rms_error,
            "stable": self.stable, "stability": self.stability,
            "verdict": self.own.verdict, "reason": self.own.reason})


@dataclass
class Advice:
    """The answer of :func:`advise`: rows ranked best first (module docstring)."""

    scenario: str
    overrides: list[str]
    duration: float
    dt: float
    tail_start: float
    positions: list[list[float]]
    offset: float
    rows: list[AdviceRow]
    combination: str
    period: float
    where: str = ""
    budget: float | None = None   # CPU s per orbit analysis; None: not analysed

    @property
    def best(self) -> str | None:
        """The first-ranked allocator that tracks from at least one start (None: none)."""
        return next((r.allocator for r in self.rows if r.tracking_starts), None)

    @property
    def tracks(self) -> bool:
        return self.best is not None

    def rests_on(self) -> str:
        n = len(self.positions)
        return (f"{n} starts (the scenario's own and {n - 1} with initial.position moved "
                f"{self.offset:g} m), {self.duration:g} s each at dt = {self.dt:g} s; tail t >= "
                f"{self.tail_start:g} s; "
                + ("stability not analysed" if self.budget is None else
                   "stability on the periodic orbit (Floquet), each margin with the other "
                   f"effects off, at most {self.budget:g} s of CPU each"))

    def table(self) -> str:
        """The ranked table as text (what ``tiltalloc advise`` prints)."""
        heads = [("#", ""), ("allocator", ""), ("tracks", "starts"),
                 ("tail effort", "rad²/s²"), ("drift", "per period"), ("at limit", "s"),
                 ("stable on orbit", "margins"), ("verdict", "own start")]
        cells = []
        for r in self.rows:
            cells.append([str(r.rank), r.allocator, f"{r.tracking_starts}/{r.starts}",
                          M._g(r.own.tail_effort, 5), M._g(r.drift_per_period, 2),
                          M._g(r.own.time_at_limit, 3), r.stability.get("cell", "-"),
                          r.own.verdict])
        width = [max(len(h[0]), len(h[1]), *(len(c[i]) for c in cells))
                 for i, h in enumerate(heads)]
        left = {1, 6, 7}

        def line(vals):
            return "  ".join(f"{v:<{w}}" if i in left else f"{v:>{w}}"
                             for i, (v, w) in enumerate(zip(vals, width, strict=True))).rstrip()

        out = [f"advise {self.scenario}" + (f" ({' '.join(self.overrides)})"
                                            if self.overrides else "")
               + f": {self.combination}",
               f"rests on: {self.rests_on()}" + (f"; ran {self.where}" if self.where else ""),
               "", line([h[0] for h in heads]), line([h[1] for h in heads])]
        out += [line(c) for c in cells]
        out += ["", "ranked by: tracks (share of starts), then stable on the orbit, then "
                f"tail effort (lowest first; within {100 * EFFORT_TIE:g} % of the lowest: "
                "equal, the lower drift per period first)",
                f"tail effort = mean omega^2 sum over t >= {self.tail_start:g} s of the run "
                "from the scenario's own start (whole run: "
                + ", ".join(f"{r.allocator} {M._g(r.own.mean_effort, 5)}" for r in self.rows)
                + ")",
                f"drift per period = split rate over the last 10 % x the period "
                f"{self.period:.4g} s (3-D: largest null-space coordinate change per period)",
                "", "verdicts (run from the scenario's own start):"]
        wn = max(len(r.allocator) for r in self.rows) if self.rows else 0
        for r in self.rows:
            out.append(f"  {r.allocator:<{wn}}  {r.own.verdict}: {r.own.reason}")
            others = sorted(set(r.start_verdicts[1:]))
            if others:
                out.append(f"  {'':<{wn}}  other starts: " + ", ".join(
                    f"{r.start_verdicts[1:].count(v)} {v}" for v in others))
        out += ["", "stability on the orbit:"]
        for r in self.rows:
            out.append(f"  {r.allocator:<{wn}}  {r.stability.get('line', '-')}")
        best = self.best
        out += ["", f"answer: {best}" + (
            f" (tracks from {self.rows[0].tracking_starts}/{self.rows[0].starts} starts"
            f"; {self.rows[0].stability.get('cell', 'not analysed')} on the orbit)"
            if best == self.rows[0].allocator else "")
            if best else "answer: no allocator tracks from any start"]
        return "\n".join(out)

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "overrides": self.overrides,
            "combination": self.combination, "duration": self.duration, "dt": self.dt,
            "tail_start": self.tail_start, "period": self.period,
            "start_positions": self.positions, "offset": self.offset,
            "rests_on": self.rests_on(), "best": self.best,
            "ranked_by": ["tracks_share (desc)", "stable (true first)", "tail_effort (asc)"],
            "thresholds": M.thresholds(), "rows": [r.to_dict() for r in self.rows]})

    def plot(self, fig=None):
        """Tail effort per allocator (bars), shaded by the share of starts that track."""
        import matplotlib.pyplot as plt  # deferred: only when a figure is drawn

        if fig is None:
            fig = plt.figure(figsize=(7, 3.5))
        ax = fig.subplots()
        names = [r.allocator for r in self.rows]
        vals = [r.own.tail_effort for r in self.rows]
        ax.bar(names, vals, color=[plt.cm.Greens(0.3 + 0.7 * r.tracks_share)
                                   for r in self.rows], edgecolor="0.3")
        for i, r in enumerate(self.rows):
            ax.annotate(f"{r.tracking_starts}/{r.starts}", (i, vals[i]), ha="center",
                        va="bottom", fontsize=8)
        ax.set_ylabel(r"tail mean $\omega_1^2+\omega_2^2$ [rad$^2$/s$^2$]")
        ax.set_title(f"advise {self.scenario}: tail effort (labels: starts that track)")
        lo = min((v for v in vals if math.isfinite(v)), default=0.0)
        if lo > 0:
            ax.set_ylim(0.95 * lo, None)
        fig.tight_layout()
        return fig


def _combination(sc) -> str:
    """The scenario's controller and motors in words: "50 Hz, 1 sample delay, 50 ms motors"."""
    rate = float(sc.get("controller.rate"))
    delay = int(sc.get("controller.delay"))
    tau = float(sc.get("motor.time_constant"))
    parts = [f"{rate:g} Hz" if rate > 0 else "continuous controller"]
    if rate > 0:
        parts.append(f"{delay} sample{'s' if delay != 1 else ''} delay")
    parts.append(f"{1000 * tau:g} ms motors" if tau > 0 else "ideal motors")
    lo, hi = float(sc.get("limits.omega_min")), float(sc.get("limits.omega_max"))
    parts.append(f"omega in [{lo:g}, {hi:g}] rad/s")
    return ", ".join(parts)


def stability(sc, allocator: str) -> dict[str, Any]:
    """The orbit's stability and margins, judged at the scenario's own delay and motor lag.

    ``stable`` is the tracking error's: every tracking multiplier inside the unit circle and
    the scenario's delay and lag inside their margins; a null space that grows (pinv's
    drift) is said beside it (``null_space_grows``), the drift column measures it.

    Rests on :func:`tiltalloc.analysis.floquet_margins.floquet_with_margins` (without the
    whole-input gain scan).  Returns a plain dict: ``stable`` (bool, or None when the
    analysis failed), ``cell`` (the table's short text), ``line`` (the sentence), and the
    numbers it rests on."""
    from .floquet_margins import floquet_with_margins  # deferred: SciPy, the orbit

    try:
        res = floquet_with_margins(sc, allocator, whole_input=False)
    except Exception as exc:  # noqa: BLE001 - a failed analysis is a cell, not a crash
        why = f"{type(exc).__name__}: {shorten(str(exc), 160)}"
        return {"stable": None, "cell": "failed", "line": f"the orbit analysis failed: {why}",
                "error": why}
    m = res.margins or {}
    tr = float(np.max(np.abs(res.tracking))) if len(res.tracking) else 0.0
    orbit_ok = tr < 1.0
    out: dict[str, Any] = {"orbit_verdict": res.verdict(), "max_tracking_multiplier": tr,
                           "period": res.period}
    if "error" in m or "largest_stable_delay_samples" not in m:
        out.update(stable=orbit_ok if not orbit_ok else None,
                   cell="yes, margins -" if orbit_ok else "no",
                   line=f"{res.verdict()}; margins: {m.get('error') or m.get('note', '-')}")
        return out
    k = m["largest_stable_delay_samples"]
    tau_b = float(m["motor_lag_boundary_s"])
    d, tau = int(m["scenario_delay_samples"]), float(m["scenario_motor_time_constant_s"])
    rate = float(m["rate_Hz"])
    delay_ok = k is None or (k >= 0 and d <= k)
    lag_ok = tau < tau_b
    out.update(largest_stable_delay_samples=k, motor_lag_boundary_s=tau_b,
               delay_samples=d, motor_time_constant_s=tau, rate_Hz=rate,
               rate_source=m.get("rate_source"),
               lowest_stable_rate_Hz=m.get("lowest_stable_rate_Hz"),
               simulated_from_start=m.get("simulated_from_start"))
    out["stable"] = bool(orbit_ok and delay_ok and lag_ok)
    ktxt = "> 64" if k is None else ("none" if k < 0 else f"<= {k}")
    nl = np.abs(res.null)
    out["null_space_grows"] = bool(len(nl) and np.any(nl > 1.0 + 1e-6))  # floquet.NEUTRAL
    grows = ", null space grows" if out["null_space_grows"] else ""
    cell = (f"{'yes' if out['stable'] else 'no'}{grows} (delay {d} of {ktxt}, "
            f"tau {tau:g} of < {tau_b:.3g} s)")
    out["cell"] = cell
    out["line"] = (f"{res.verdict()}; at {rate:g} Hz ({m.get('rate_source')}) stable up to "
                   f"{ktxt} samples of delay (scenario {d}), motor lag stable for tau < "
                   f"{tau_b:.4g} s (scenario {tau:g} s); each margin with the other effects "
                   "off, small perturbations about the orbit")
    return out


def _runs(specs: tuple) -> list[M.RunMetrics]:
    """One engine task: an allocator's runs from every start."""
    return [_run_one(sp).metrics for sp in specs]


class _OverBudget(BaseException):
    """The task's CPU budget is spent (a BaseException: no ``except Exception`` of the
    analysis may swallow it)."""


def _over_budget(signum, frame):  # pragma: no cover - runs on SIGPROF
    raise _OverBudget


def stability_task(sc, name: str, budget: float) -> dict[str, Any]:
    """One engine task: :func:`stability` of one allocator within ``budget`` seconds of
    CPU.  The budget is the process's profiling timer (``ITIMER_PROF``: CPU, not wall time,
    which on a loaded machine says little); when it fires the analysis is abandoned and
    the cell says so.  Without the timer (not POSIX) the analysis runs unbounded."""
    timer = hasattr(signal, "setitimer") and hasattr(signal, "SIGPROF")
    old = None
    try:
        if timer:
            old = signal.signal(signal.SIGPROF, _over_budget)
            signal.setitimer(signal.ITIMER_PROF, float(budget))
        return stability(sc, name)
    except _OverBudget:
        return {"stable": None, "cell": f"not decided in {budget:g} s",
                "line": f"not decided within its budget of {budget:g} s of CPU (the Floquet "
                        "analysis of this orbit takes longer: run `tiltalloc analyze` on it, "
                        "or give --stability-budget)",
                "timed_out": True}
    finally:
        if timer:
            signal.setitimer(signal.ITIMER_PROF, 0.0)
            signal.signal(signal.SIGPROF, old if old is not None else signal.SIG_DFL)


def stabilities(sc, names: list[str], budget: float = BUDGET, workers: int | None = None,
                progress: bool = False) -> dict[str, dict[str, Any]]:
    """:func:`stability` of each allocator, one engine task each (:func:`stability_task`,
    forked workers: they inherit the analyses' imports and compiled kernels), each given
    ``budget`` seconds of CPU: one that has not finished by then is abandoned and its cell
    says so.  An orbit analysis off the circle can take minutes (the Magnus steps of a
    non-autonomous loop); the budget keeps ``advise`` short and says what it did not
    decide."""
    from . import floquet_margins, linear  # noqa: F401 - imported once, here: the forked
    # workers inherit them (python-control and SciPy took 20 s of a worker's budget)

    out: dict[str, dict[str, Any]] = {}

    def done(task, res):
        out[task[1]] = res
        return 1

    def failed(task, exc):
        out[task[1]] = {"stable": None, "cell": "failed",
                        "line": f"the orbit analysis ended without a result "
                                f"({type(exc).__name__}: {shorten(str(exc), 120)})"}
        return 1

    slots = max(1, workers or E.default_workers(len(names)))
    where = E.PROCESSES if slots > 1 and len(names) > 1 else E.INPROCESS
    E.execute(stability_task, [(sc, n, float(budget)) for n in names], done,
              scheduler=where, workers=slots, on_error=failed, progress=progress,
              desc="orbit analyses")
    return out


def _period(sc) -> float:
    """The reference's period [s] (the 3-D loop gives it as a key; a planar path's object)."""
    if sc.loop.keys:
        return float(sc.get("reference.period"))
    return float(sc.reference.period)


def _drift_per_period(m: M.RunMetrics, period: float) -> float:
    if m.null_drift is not None:  # the 3-D loop: already per period
        return float(m.null_drift)
    return abs(m.split_rate) * period if math.isfinite(m.split_rate) else math.nan


#: tail efforts within this fraction of the lowest one are taken as equal; the drift per
#: period decides between them (a drift that costs nothing now runs into a limit later)
EFFORT_TIE = 0.01


def _rank(rows: list[AdviceRow]) -> list[AdviceRow]:
    """Best first: tracks share, then stable on the orbit, then tail effort (ties within
    :data:`EFFORT_TIE` broken by the lower drift per period), then the name."""
    def eff(r):
        ok = r.own.verdict == "tracks" and math.isfinite(r.own.tail_effort)
        return r.own.tail_effort if ok else math.inf

    def cls(r):
        return (-r.tracks_share, {True: 0, None: 1, False: 2}[r.stable])

    low: dict[tuple, float] = {}
    for r in rows:
        low[cls(r)] = min(low.get(cls(r), math.inf), eff(r))

    def key(r):
        e = eff(r)
        tied = math.isfinite(e) and e <= (1.0 + EFFORT_TIE) * low[cls(r)]
        d = r.drift_per_period if math.isfinite(r.drift_per_period) else math.inf
        return (*cls(r), 0.0 if tied else e, d, r.allocator)

    return sorted(rows, key=key)


def advise(scenario, allocators: list[str] | None = None, *, starts: int = STARTS,
           duration: float = DURATION, offset: float = OFFSET,
           overrides: dict | list | None = None, stability_analysis: bool = True,
           budget: float = BUDGET,
           workers: int | None = None, scheduler: str | None = None,
           progress: bool = False) -> Advice:
    """Run every applicable allocator from a few starts, analyse each orbit, rank them.

    Parameters
    ----------
    scenario : str or Scenario
        A built-in name, a TOML path or a loaded scenario.
    allocators : list of str, optional
        Default :func:`applicable_allocators`.
    starts : int
        Starts per allocator (>= 1): the scenario's own and ``starts - 1`` moved.
    duration : float
        Simulated time of each run [s].
    offset : float
        Distance of the moved starts' position from the scenario's [m].
    overrides : dict or list of ``"KEY=VALUE"``, optional
    stability_analysis : bool
        Analyse each orbit (the slower part); False leaves the column "not analysed".
    budget : float
        Seconds each orbit analysis may take (:func:`stabilities`).
    workers, scheduler : see :func:`tiltalloc.alloc.engine.execute`.
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    Advice
    """
    sc = load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(overrides)
    for what, v, ok, want in (
            ("starts", starts, lambda x: x >= 1 and int(x) == x, "an integer >= 1"),
            ("duration", duration, lambda x: x > 0, "a finite number > 0 [s]"),
            ("offset", offset, lambda x: x >= 0, "a finite number >= 0 [m]"),
            ("budget", budget, lambda x: x > 0, "a finite number > 0 [s]")):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not ok(v):
            raise ConfigError(f"{what} = {shorten(v)} is not valid: expected {want}")
    names = (check_allocators(sc, allocators) if allocators is not None
             else applicable_allocators(sc))
    if not names:
        raise ConfigError(f"no allocator applies to the {sc.loop.name} loop of {sc.name}")
    positions = start_offsets(sc, int(starts), float(offset))
    scen = [sc.with_overrides({"initial.position": p}) if i else sc
            for i, p in enumerate(positions)]
    tasks = [(tuple(RunSpec(s, n, float(duration), label=n, timing_samples=0)
                    for s in scen),) for n in names]
    results: dict[str, list[M.RunMetrics]] = {}

    def done(task, value):
        results[task[0][0].allocator] = value
        return 1

    def failed(task, exc):
        why = f"{type(exc).__name__}: {exc}"
        results[task[0][0].allocator] = [
            M.failed_metrics(sc.name, sp.allocator, float(duration), why) for sp in task[0]]
        return 1

    steps = len(names) * len(scen) * float(duration) / float(sc.get("sim.dt"))
    where = E.placement(scheduler, steps * STEP_SECONDS, workers)
    if where != E.INPROCESS and scheduler is None:
        _warm([RunSpec(sc, n) for n in names])  # numba #4807: compile here, first
    E.execute(_runs, tasks, done, scheduler=where,
              workers=workers or E.default_workers(len(tasks)), on_error=failed,
              progress=progress, desc=f"advise {sc.name}")
    stab = (stabilities(sc, names, budget, workers, progress) if stability_analysis
            else {})
    period = _period(sc)
    rows = []
    for n in names:
        ms = results[n]
        st = stab.get(n, {"stable": None, "cell": "not analysed", "line": "not analysed"})
        rows.append(AdviceRow(n, len(ms), sum(m.verdict == "tracks" for m in ms),
                              [m.verdict for m in ms], ms[0], _drift_per_period(ms[0], period),
                              st))
    rows = _rank(rows)
    for i, r in enumerate(rows, 1):
        r.rank = i
    return Advice(sc.name, list(sc.overrides), float(duration), float(sc.get("sim.dt")),
                  M._tail_start(float(duration)), positions, float(offset), rows,
                  _combination(sc), period,
                  where="in this process" if where == E.INPROCESS else f"on {where} workers",
                  budget=float(budget) if stability_analysis else None)


def run_cli(args) -> int:
    """``tiltalloc advise``: 0 when an allocator tracks, 1 when none does (2: bad input)."""
    if args.json:
        check_output_path(args.json, allow_stdout=True)
    sc = load_scenario(args.scenario, args.sets)
    names = args.allocators.split(",") if args.allocators else None
    quiet = args.quiet
    adv = advise(sc, names, starts=args.starts, duration=args.duration,
                 stability_analysis=not args.no_stability, budget=args.stability_budget,
                 progress=not args.no_progress and not quiet and sys.stderr.isatty())
    text = json.dumps(adv.to_dict(), indent=1, allow_nan=False) + "\n"
    if args.json == "-":
        sys.stdout.write(text)
    else:
        if not quiet:
            print(adv.table())
        if args.json:
            write_text(args.json, text)
            if not quiet:
                print(f"wrote {args.json}")
    if not adv.tracks:
        print(f"tiltalloc: no allocator tracks {sc.name} from any of its "
              f"{len(adv.positions)} starts", file=sys.stderr)
        return 1
    return 0
