"""Stability checks for an allocator: assertion helpers and the conformance battery.

The helpers take a :class:`~tiltalloc.SimulationResult` (or run one) and raise an
``AssertionError`` whose message gives the numbers -- what was measured, the bound, and
when -- so that a failing test says what broke::

    from tiltalloc.testing import assert_tracks, assert_respects_limits
    res = tiltalloc.simulate("fl3", MyAllocator(), duration=25.0)
    assert_tracks(res, tol=1e-3, after=20.0)

The **conformance battery** is the same set of checks that guards the built-in methods.
In a test file::

    from tiltalloc.testing import conformance
    TestMyAllocator = conformance(MyAllocator)      # collected by pytest: one item per check

or from the command line, with the pytest plugin that installing tiltalloc brings::

    pytest --tiltalloc-allocator=mypackage.mymodule:MyAllocator

Its checks (each its own test item, named after the property it checks):

================================================  ==========================================
item                                              property
================================================  ==========================================
``test_tracks_circle[LOOP]``                      every loop the method applies to tracks the
                                                  circle: error <= ``TRACK_TOL`` after
                                                  ``TRACK_AFTER`` in a ``DURATION`` run
``test_tracks_ellipse[LOOP]``                     the same on the ellipse of the built-in
                                                  scenario ``ellipse``
``test_finite_on_random_problems[LOOP]``          ``allocate()`` on random problems of the
                                                  loop's shape: finite ``u`` of the right
                                                  shape and a valid status
``test_finite_on_degenerate_problems[LOOP-CASE]`` ``allocate()`` on a singular ``B``, a
                                                  non-finite ``nu`` or ``B``, an empty box:
                                                  finite ``u``; non-finite input gives
                                                  ``FALLBACK``, ``SINGULAR`` or ``NONFINITE``
``test_respects_bounds_on_random_problems[LOOP]`` (``honours_limits``) ``lo <= u <= hi`` on
                                                  random bounded problems
``test_respects_limits_in_loop[LOOP]``            (``honours_limits``) omega limits and the
                                                  rate caps in a run where they are active
                                                  (``LIMIT_OVERRIDES``)
``test_holds_split[LOOP]``                        (``holds_split``) the thrust split stays
                                                  within ``SPLIT_MAX_ANGLE`` after
                                                  ``TRACK_AFTER`` (loops with a null space)
``test_converges_from_random_starts[LOOP]``       tracks from ``STARTS`` random starts in the
                                                  neighbourhood ``START_POSITION``,
                                                  ``START_VELOCITY``
``test_tracks_under_mass_mismatch[LOOP-SIGN]``    stays within ``MISMATCH_TOL`` of the
                                                  path when the plant's mass is 10 % off
                                                  the controller's (a steady offset of the
                                                  loop's own; needs the key ``plant.mass``)
================================================  ==========================================

A method declares the properties it claims with class attributes of
:class:`~tiltalloc.Allocator` (``honours_limits``, ``holds_split``); the battery checks
exactly those and reports the others as skipped.  A method that claims ``any_shape`` (every
built-in and library method does) also gets the random and degenerate problems of
:data:`GENERAL_SHAPES` (4 x 6, 6 x 8) in the three ``allocate()`` checks of its first loop.
The battery calls ``allocate()`` directly on its own problems as well as inside the loop, so
a method whose raw output is non-finite fails even though the loop would turn that output
into a stop.

The neighbourhood of the random starts, ``|dp| <= 1 m`` and ``|dv| <= 0.5 m/s`` around each
scenario's initial position and velocity (uniform in each disc), is where the built-in
``pinv`` converges from every start in all three loops: on a grid of 24 x 24 directions on
its boundary FL3 + ``pinv`` keeps both propellers above 11 rad/s; the first starts from
which it loses the circle lie at ``|dv|`` = 0.75 m/s (a propeller speed crosses zero).
``tests/test_testing.py`` checks both on a grid of directions.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["assert_tracks", "assert_respects_limits", "assert_holds_split",
           "assert_no_nonfinite", "assert_converges_from", "assert_certified",
           "assert_allocates_finite", "assert_allocates_within_bounds", "random_problems",
           "GENERAL_SHAPES", "N_GENERAL_PROBLEMS",
           "degenerate_problems", "random_starts", "conformance", "Conformance",
           "resolve_allocator", "load_spec", "ellipse_scenario", "DURATION", "TRACK_TOL",
           "TRACK_AFTER",
           "SPLIT_MAX_ANGLE", "START_POSITION", "START_VELOCITY", "STARTS", "LIMIT_OVERRIDES",
           "MASS_MISMATCH", "MISMATCH_TOL", "N_RANDOM_PROBLEMS", "DEGENERATE_CASES"]

# --- the battery's numbers (module constants, so a test or a user can read them) -----------
DURATION = 25.0          # s: length of every run of the battery
TRACK_TOL = 1e-3         # m: largest position error allowed after TRACK_AFTER
TRACK_AFTER = 20.0       # s: end of the transient (the designed poles are at -1 or -2)
SPLIT_MAX_ANGLE = 1e-3   # rad: largest |split| after TRACK_AFTER for a split-holding method
START_POSITION = 1.0     # m: radius of the random initial position offsets
START_VELOCITY = 0.5     # m/s: radius of the random initial velocity offsets
STARTS = 8               # random starts per loop
MASS_MISMATCH = 0.1      # relative error of the plant's mass against the controller's
MISMATCH_TOL = 2.0       # m: largest position error after TRACK_AFTER under that mismatch
#   (the controller's model is then wrong: every loop settles at a steady offset of its own,
#   0.5 m (gait) to 1.2 m (FL3), the same for every built-in; a lost loop is far beyond)
N_RANDOM_PROBLEMS = 200  # random problems per loop shape
#: the m x n shapes (beyond the loops' 2 x 3 and 2 x 2) whose random and degenerate problems
#: the battery also draws for a method that claims ``any_shape``: a 4 x 6 mixer, a 6 x 8
#: tilt-rotor quadrotor
GENERAL_SHAPES: tuple[tuple[int, int], ...] = ((4, 6), (6, 8))
N_GENERAL_PROBLEMS = 50  # random problems per general shape
#: scenario overrides under which the omega limits and rate caps are active in each loop
#: (``pinv`` violates every one of them in a DURATION run; ``qp`` meets them)
LIMIT_OVERRIDES: dict[str, dict[str, Any]] = {
    "fl3": {"limits.omega_min": 40.0, "limits.tilt_rate": 5.0},
    "gait": {"limits.omega_min": 20.0, "limits.omega_max": 120.0},
    "fl4": {"limits.omega_min": 65.0, "limits.tilt_rate": 60.0},
}
#: loops whose problem has a null space (where a split can drift or be held)
SPLIT_LOOPS = ("fl3", "fl4")
#: the built-in scenario of each loop on the circle; on the ellipse every loop flies the
#: reference of the built-in scenario ``ellipse`` (FL3 on an ellipse 12 m x 8 m)
CIRCLE_SCENARIOS = {"fl3": "fl3", "gait": "gait", "fl4": "fl4"}
ELLIPSE = "ellipse"
DEGENERATE_CASES = ("singular-B", "nonfinite-nu", "nonfinite-B", "empty-box")
#: statuses allowed where the input itself is not finite
_NONFINITE_OK = ("fallback", "singular", "nonfinite")


def _status_names() -> tuple[str, ...]:
    """Labels of the statuses an allocation may return, indexed by code (OK .. NONFINITE)."""
    from tiltalloc.alloc.status import Status

    return tuple(st.label for st in Status if st <= Status.NONFINITE)


def _label(result) -> str:
    return f"{result.scenario.name} + {result.allocator}"


def _t_of(result, i: int) -> float:
    return float(result["t"][i])


def _stopped(result) -> str:
    return (f"{_label(result)}: the run stopped at t = {result.stop_time:.4g} s "
            f"({result.status}): {result.message}")


# --- helpers on a result ------------------------------------------------------------------

def assert_tracks(result, tol: float = TRACK_TOL, after: float = TRACK_AFTER) -> None:
    """Assert the position error stays within ``tol`` from ``after`` to the end of the run.

    Parameters
    ----------
    result : SimulationResult
    tol : float
        Largest position error [m] allowed for ``t >= after``.
    after : float
        Start of the checked window [s] (the transient before it is not checked).

    Raises
    ------
    AssertionError
        If the run stopped, or the error exceeds ``tol``; the message gives the largest
        error, when it occurred and the bound.
    """
    if not result.ok:
        raise AssertionError(_stopped(result))
    t, err = result["t"], result["err"]
    if t[-1] < after:
        raise ValueError(f"after={after:g} s is beyond the end of the run (t = {t[-1]:g} s)")
    win = t >= after
    e = err[win]
    if not np.all(np.isfinite(e)):
        i = int(np.flatnonzero(win)[np.argmax(~np.isfinite(e))])
        raise AssertionError(f"{_label(result)}: position error is {err[i]} at t = "
                             f"{_t_of(result, i):.4g} s")
    i = int(np.flatnonzero(win)[np.argmax(e)])
    if err[i] > tol:
        raise AssertionError(
            f"{_label(result)} does not track: position error {err[i]:.3g} m at t = "
            f"{_t_of(result, i):.4g} s exceeds tol = {tol:g} m (largest for t >= {after:g} s; "
            f"{err[-1]:.3g} m at the end, t = {t[-1]:.4g} s)")


def _limit_rows(result) -> list[tuple[str, np.ndarray, np.ndarray, bool]]:
    """(what, value, bound, is_lower) for every limit of the result's loop (design section 6)."""
    sc = result.scenario
    spec = sc.loop
    wmin = float(sc.get("limits.omega_min"))
    wmax = float(sc.get("limits.omega_max"))
    g = float(sc.get("limits.rate_gain"))
    tilt = float(sc.get("limits.tilt_rate"))
    rows: list[tuple[str, np.ndarray, np.ndarray, bool]] = []

    def const(v: float, like: np.ndarray) -> np.ndarray:
        return np.full_like(like, v)

    if spec.tilt_scheduled:  # the scheduled loop's inputs are the squared speeds
        for i in (1, 2):
            q = result[f"q{i}_cmd"]
            rows.append((f"q{i}_cmd = omega{i}^2 (limits.omega_min^2)", q,
                         const(max(wmin, 0.0) ** 2, q), True))
            if math.isfinite(wmax):
                rows.append((f"q{i}_cmd = omega{i}^2 (limits.omega_max^2)", q,
                             const(wmax ** 2, q), False))
        return rows
    for i in (1, 2):
        w = result[f"omega{i}"]
        rows.append((f"omega{i} (limits.omega_min)", w, const(wmin, w), True))
        if math.isfinite(wmax):
            rows.append((f"omega{i} (limits.omega_max)", w, const(wmax, w), False))
        if spec.order == 3:  # input omega': the first-order rate bound
            d = result[f"domega{i}"]
            rows.append((f"omega{i}' (rate cap -gamma (omega - omega_min))", d,
                         -g * (w - wmin), True))
            if math.isfinite(wmax):
                rows.append((f"omega{i}' (rate cap gamma (omega_max - omega))", d,
                             g * (wmax - w), False))
        else:  # input omega'': its second-order form
            dw, dd = result[f"domega{i}"], result[f"ddomega{i}"]
            rows.append((f"omega{i}'' (rate cap -2 gamma omega' - gamma^2 (omega - omega_min))",
                         dd, -2 * g * dw - g * g * (w - wmin), True))
            if math.isfinite(wmax):
                rows.append((f"omega{i}'' (rate cap -2 gamma omega' + gamma^2 (omega_max - "
                             "omega))", dd, -2 * g * dw + g * g * (wmax - w), False))
    if math.isfinite(tilt):
        tilt_input = spec.input_names[-1]  # dalpha (fl3) or ddalpha (fl4)
        a = result[tilt_input]
        name = "alpha" + "'" * (spec.order - 2)
        rows.append((f"{name} (limits.tilt_rate)", a, const(-tilt, a), True))
        rows.append((f"{name} (limits.tilt_rate)", a, const(tilt, a), False))
    return rows


def assert_respects_limits(result, rtol: float = 1e-6, atol: float = 1e-9) -> None:
    """Assert the run kept omega within its limits and the inputs within the rate caps.

    The limits are read from the result's scenario (``limits.omega_min``, ``omega_max``,
    ``rate_gain`` = gamma, ``tilt_rate``) and checked on every recorded row, as design
    section 6 states them: omega_min <= omega <= omega_max; FL3
    ``-gamma (omega - omega_min) <= omega' <= gamma (omega_max - omega)``; FL4 its
    second-order form; the gait loop ``omega_min^2 <= q <= omega_max^2``; ``|alpha'|``
    (FL4: ``|alpha''|``) <= ``tilt_rate``.  A value counts as outside when it passes its
    bound by more than ``atol + rtol |bound|``.

    Raises
    ------
    AssertionError
        Naming each violated limit with its worst value, the bound and the time.
    """
    t = result["t"]
    bad = []
    for what, v, b, lower in _limit_rows(result):
        over = (b - v) if lower else (v - b)
        tol = atol + rtol * np.abs(b)
        viol = np.where(np.isfinite(b), over - tol, -np.inf)
        viol = np.where(np.isnan(v), np.inf, viol)
        if np.any(viol > 0):
            i = int(np.argmax(viol))
            n = int(np.count_nonzero(viol > 0))
            bad.append(f"{what}: {v[i]:.6g} at t = {t[i]:.4g} s is {'below' if lower else 'above'}"
                       f" the bound {b[i]:.6g} by {over[i]:.3g} ({n} of {len(t)} rows)")
    if bad:
        raise AssertionError(f"{_label(result)} violates its limits:\n  " + "\n  ".join(bad))


def assert_holds_split(result, max_angle: float = SPLIT_MAX_ANGLE,
                       after: float = TRACK_AFTER) -> None:
    """Assert the thrust split angle stays within ``max_angle`` for ``t >= after``.

    The split (column ``split``) is the angle of the net thrust from the propellers' mid
    line: 0 with equal thrusts.  A split-holding method keeps it there; the drift of
    ``pinv`` moves it (by about 5e-4 rad/s in FL3, 2e-3 rad/s in FL4).

    Raises
    ------
    AssertionError
        With the largest |split|, when it occurred, and the split's rate over the window.
    """
    if not result.ok:
        raise AssertionError(_stopped(result))
    t, s = result["t"], result["split"]
    if t[-1] < after:
        raise ValueError(f"after={after:g} s is beyond the end of the run (t = {t[-1]:g} s)")
    win = t >= after
    a = np.abs(s[win])
    i = int(np.flatnonzero(win)[np.argmax(a)])
    if not abs(s[i]) <= max_angle:
        rate = (float(np.polyfit(t[win], s[win], 1)[0]) if np.count_nonzero(win) > 2
                else math.nan)
        raise AssertionError(
            f"{_label(result)} does not hold the split: split angle {s[i]:+.3g} rad at t = "
            f"{t[i]:.4g} s, |.| > max_angle = {max_angle:g} rad (t >= {after:g} s; "
            f"split rate {rate:+.2e} rad/s)")


def assert_no_nonfinite(result) -> None:
    """Assert the run produced no NaN or infinity, neither in its data nor as a stop.

    Raises
    ------
    AssertionError
        With the first column and time that went non-finite, or the stop's message.
    """
    if result.status == "nonfinite":
        raise AssertionError(_stopped(result))
    d = result.data
    bad = ~np.isfinite(d)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise AssertionError(f"{_label(result)}: column {result.columns[j]!r} is {d[i, j]} "
                             f"at t = {d[i, 0]:.4g} s (row {i})")
    names = _status_names()
    st = result["status"].astype(int)
    code = names.index("nonfinite")
    if np.any(st == code):
        i = int(np.argmax(st == code))
        raise AssertionError(f"{_label(result)}: allocation status 'nonfinite' at t = "
                             f"{_t_of(result, i):.4g} s")


# --- allocator resolution -----------------------------------------------------------------

@dataclass
class _Target:
    """What the battery runs: where instances come from and what they claim."""

    label: str
    source: Any                  # an Allocator subclass, an instance or a registered name
    options: dict[str, Any]
    loops: tuple[str, ...]
    honours_limits: bool
    holds_split: bool
    any_shape: bool = False

    def make(self, scenario=None):
        """A fresh instance (the instance itself if one was given) with the scenario's
        ``[allocator]`` options under the explicit ones, as :func:`tiltalloc.simulate`
        builds a registered method."""
        import inspect

        from tiltalloc.alloc import load_scenario
        from tiltalloc.alloc.allocators import make_allocator

        if not isinstance(self.source, (str, type)):
            return self.source
        opts: dict[str, Any] = {}
        if scenario is not None:
            opts.update(load_scenario(scenario).allocator_options())
        opts.update(self.options)
        if isinstance(self.source, str):
            return make_allocator(self.source, **opts)
        try:
            inspect.signature(self.source).bind(**opts)
        except TypeError:  # a class whose __init__ takes no scenario options
            opts = dict(self.options)
        except ValueError:  # no signature to inspect
            pass
        return self.source(**opts)


def resolve_allocator(allocator, options: dict[str, Any] | None = None) -> _Target:
    """Turn an Allocator subclass, an instance or a registered name into a battery target.

    Raises
    ------
    TypeError
        For anything else; :class:`~tiltalloc.UnknownAllocatorError` for an unknown name.
    """
    from tiltalloc.alloc.allocators import Allocator, make_allocator

    opts = dict(options or {})
    if isinstance(allocator, _Target):
        return allocator
    if isinstance(allocator, str):
        proto, label = make_allocator(allocator, **opts), allocator
    elif isinstance(allocator, type) and issubclass(allocator, Allocator):
        proto = allocator(**opts)
        # a subclass of a registered class inherits its name: call it by its own
        label = allocator.__dict__.get("name") or allocator.__name__
    elif isinstance(allocator, Allocator):
        if opts:
            raise TypeError("options go with an Allocator class or name, not an instance")
        proto = allocator
        label = allocator.name or type(allocator).__name__
    else:
        raise TypeError(f"expected an Allocator subclass, an Allocator instance or a "
                        f"registered allocator name, got {allocator!r}")
    return _Target(label, allocator, opts, tuple(proto.loops),
                   bool(getattr(proto, "honours_limits", False)),
                   bool(getattr(proto, "holds_split", False)),
                   bool(getattr(proto, "any_shape", False)))


def _run(scenario, allocator, overrides: dict[str, Any] | None = None,
         duration: float = DURATION):
    from tiltalloc.alloc import simulate

    return simulate(scenario, allocator, duration=duration, overrides=overrides or None)


# --- random starts ------------------------------------------------------------------------

def random_starts(scenario, count: int = STARTS, seed: int = 0,
                  position: float = START_POSITION, velocity: float = START_VELOCITY
                  ) -> list[dict[str, Any]]:
    """Initial-state overrides drawn uniformly in the discs ``|dp| <= position`` and
    ``|dv| <= velocity`` around the scenario's initial position and velocity."""
    from tiltalloc.alloc import load_scenario

    sc = load_scenario(scenario)
    p0 = np.asarray(sc.get("initial.position"), dtype=float)
    v0 = np.asarray(sc.get("initial.velocity"), dtype=float)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        a, b = rng.uniform(0.0, 2 * np.pi, 2)
        rp, rv = position * math.sqrt(rng.random()), velocity * math.sqrt(rng.random())
        out.append({"initial.position": [float(p0[0] + rp * math.cos(a)),
                                         float(p0[1] + rp * math.sin(a))],
                    "initial.velocity": [float(v0[0] + rv * math.cos(b)),
                                         float(v0[1] + rv * math.sin(b))]})
    return out


def _sweep_execute():
    """The sweep engine's ``execute`` where this tiltalloc has one (else None)."""
    try:
        from tiltalloc.analysis import sweep
    except ImportError:
        return None
    return getattr(sweep, "execute", None)


def _one_start(i: int, scenario, allocator, overrides: dict[str, Any], duration: float,
               after: float) -> tuple[int, dict[str, Any]]:
    """Random start ``i``: the numbers :func:`assert_converges_from` judges (a task of the
    sweep engine, so module-level and importable by reference)."""
    res = _run(scenario, allocator, overrides, duration)
    t, err = res["t"], res["err"]
    win = t >= after
    e = float(np.max(err[win])) if res.ok and np.any(win) else math.inf
    return i, {"overrides": overrides, "status": str(res.status), "stop_time": res.stop_time,
               "max_error": e, "final_error": float(err[-1])}


def _run_starts(sc, target, draws, duration: float, after: float,
                scheduler: str | None) -> list[dict[str, Any]]:
    tasks = [(i, sc, target.make(sc), ov, duration, after) for i, ov in enumerate(draws)]
    execute = _sweep_execute()
    if execute is None:
        if scheduler is not None:
            raise ValueError("scheduler= needs the sweep engine (tiltalloc.analysis.sweep), "
                             "which this tiltalloc does not have")
        return [_one_start(*task)[1] for task in tasks]
    out: dict[int, dict[str, Any]] = {}

    def on_result(task, result):
        i, rec = result
        out[i] = rec
        return len(out)

    # in this process unless a cluster is named: the battery's few short runs take less
    # than a cluster's start-up, and a test file's allocator need not import in a worker
    execute(_one_start, tasks, on_result, scheduler=scheduler,
            in_process=scheduler is None, total=len(tasks))
    return [out[i] for i in range(len(tasks))]


def assert_converges_from(scenario, allocator, starts: int = STARTS, seed: int = 0, *,
                          position: float = START_POSITION, velocity: float = START_VELOCITY,
                          duration: float = DURATION, tol: float = TRACK_TOL,
                          after: float = TRACK_AFTER,
                          overrides: dict[str, Any] | None = None,
                          scheduler: str | None = None) -> list[dict[str, Any]]:
    """Assert the loop tracks from ``starts`` random initial states.

    The starts come from :func:`random_starts` (uniform in ``|dp| <= position``,
    ``|dv| <= velocity`` around the scenario's initial state); each run lasts ``duration``
    and must keep its error within ``tol`` for ``t >= after``.  The runs go through the
    sweep engine (``tiltalloc.analysis.sweep.execute``) where this tiltalloc has one --
    in this process, or on the Dask cluster at ``scheduler`` -- else they run here, one
    after the other.

    Parameters
    ----------
    scenario : str or Scenario
    allocator : Allocator subclass, instance or registered name
    starts, seed : int
        Number of starts and the seed of their draw.
    position, velocity : float
        Radii of the neighbourhood [m], [m/s].
    duration, tol, after : float
        Run length [s], error bound [m] and start of the checked window [s].
    overrides : dict, optional
        Further scenario keys for every run.
    scheduler : str, optional
        A Dask scheduler address (``tcp://HOST:PORT``) to run the starts on; needs the
        sweep engine and an allocator the workers can import.

    Returns
    -------
    list of dict
        Per start: its ``overrides``, ``status``, ``max_error`` (after ``after``) and
        ``converged``.

    Raises
    ------
    AssertionError
        Listing every start that did not converge, with its offsets and its error.
    """
    from tiltalloc.alloc import load_scenario

    sc = load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(overrides)
    target = resolve_allocator(allocator)
    draws = random_starts(sc, starts, seed, position, velocity)
    p0 = np.asarray(sc.get("initial.position"), dtype=float)
    v0 = np.asarray(sc.get("initial.velocity"), dtype=float)
    records = _run_starts(sc, target, draws, duration, after, scheduler)
    for r in records:
        r["converged"] = bool(r["status"] == "ok" and r["max_error"] <= tol)
    bad = [r for r in records if not r["converged"]]
    if bad:
        lines = []
        for r in bad:
            dp = np.asarray(r["overrides"]["initial.position"]) - p0
            dv = np.asarray(r["overrides"]["initial.velocity"]) - v0
            what = (f"stopped ({r['status']}) at t = {r['stop_time']:.4g} s"
                    if r["status"] != "ok" else
                    f"error {r['max_error']:.3g} m after t = {after:g} s")
            lines.append(f"dp = ({dp[0]:+.3f}, {dp[1]:+.3f}) m, dv = ({dv[0]:+.3f}, "
                         f"{dv[1]:+.3f}) m/s: {what}")
        raise AssertionError(
            f"{sc.name} + {target.label}: {len(bad)} of {len(records)} random starts "
            f"(|dp| <= {position:g} m, |dv| <= {velocity:g} m/s, seed {seed}) do not converge "
            f"to tol = {tol:g} m within {duration:g} s:\n  " + "\n  ".join(lines))
    return records


# --- analysis certificates ----------------------------------------------------------------

def assert_certified(analysis) -> None:
    """Assert an analysis certifies stability.

    Accepts what :func:`tiltalloc.analyze` returns (a dict; its ``linear`` and
    ``saturation`` entries are checked), a saturation analysis or a linear analysis.

    * saturation: the analysis applies, the region-of-attraction LMI was solved
      (``ellipsoid.W``) and every initial error sampled inside it converged in the full
      nonlinear loop;
    * linear: the designed poles and the linearised loop's matched eigenvalues lie in the
      open left half-plane.

    Raises
    ------
    AssertionError
        Saying which certificate is missing and the numbers behind it.
    """
    if isinstance(analysis, dict):
        parts = [analysis[k] for k in ("linear", "saturation") if k in analysis]
        if not parts:
            raise TypeError("expected the dict of tiltalloc.analyze() (keys 'linear', "
                            "'saturation'), a saturation analysis or a linear analysis")
        for a in parts:
            assert_certified(a)
        return
    if isinstance(analysis, Exception):
        raise AssertionError(f"the analysis failed: {analysis}")
    who = (f"{getattr(analysis, 'scenario', '?')} + {getattr(analysis, 'allocator', '?')}")
    if hasattr(analysis, "ellipsoid"):  # saturation analysis
        if not analysis.applicable:
            raise AssertionError(f"{who}: no saturation certificate: {analysis.reason}")
        ell = analysis.ellipsoid or {}
        if ell.get("W") is None:
            raise AssertionError(f"{who}: the region-of-attraction LMI gave no ellipsoid "
                                 f"(status {ell.get('status')!r})")
        n, ok = analysis.n_samples, analysis.n_converged
        if n == 0 or ok < n:
            raise AssertionError(f"{who}: {n - ok} of {n} initial errors inside the "
                                 f"certified ellipsoid do not converge in the full loop")
        return
    if hasattr(analysis, "designed_poles"):  # linear analysis
        for what, z in (("designed pole", analysis.designed_poles),
                        ("linearised eigenvalue", analysis.matched)):
            z = np.asarray(z, dtype=complex)
            if len(z) and not np.max(z.real) < 0:
                k = int(np.argmax(z.real))
                raise AssertionError(f"{who}: {what} {complex(z[k]):.4g} is not in the open "
                                     f"left half-plane")
        return
    raise TypeError(f"expected an analysis result, got {type(analysis).__name__}")


# --- allocate() on the battery's own problems --------------------------------------------

def _problem(B, nu, lo, hi, up):
    from tiltalloc.alloc.allocators import AllocationProblem

    return AllocationProblem(np.asarray(B, dtype=float), np.asarray(nu, dtype=float),
                             np.asarray(lo, dtype=float), np.asarray(hi, dtype=float),
                             np.asarray(up, dtype=float))


def _thrust_inputs(loop: str) -> bool:
    """Whether ``loop``'s inputs are the squared speeds (the scheduled loop: q >= 0)."""
    from tiltalloc.alloc.loops import get_loop

    return get_loop(loop).tilt_scheduled


def _shape(loop: str, shape: tuple[int, int] | None = None
           ) -> tuple[int, np.ndarray, float]:
    """Inputs, typical column scale of B and of nu in ``loop``'s problems (or in an m x n
    ``shape``: unit columns, nu ~ 3)."""
    if shape is not None:
        return shape[1], np.ones(shape[1]), 3.0
    if _thrust_inputs(loop):  # a = (1/m) R J q: entries ~ k_f/m, nu ~ the acceleration
        return 2, np.array([1e-3, 1e-3]), 10.0
    # FL3/FL4: speed columns 2 omega k_f/m ~ 0.3, the tilt column ~ |a| ~ 10
    return 3, np.array([0.3, 0.3, 10.0]), 30.0


def random_problems(loop: str = "fl3", count: int = N_RANDOM_PROBLEMS, seed: int = 0,
                    bounded: bool = True, shape: tuple[int, int] | None = None) -> list:
    """Random well-conditioned problems of ``loop``'s shape (2 x 3, or 2 x 2 for gait), or
    of an m x n ``shape`` (e.g. one of :data:`GENERAL_SHAPES`; ``loop`` is then unused).

    ``B`` has the loop's column scales and a condition number of ``B B^T`` below 1e6;
    with ``bounded`` each input gets a box (some sides infinite) that holds ``u_pref``,
    chosen so that bounds are often active; else the box is the whole line.
    """
    n, cs, ns = _shape(loop, shape)
    m = 2 if shape is None else shape[0]
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        B = rng.standard_normal((m, n)) * cs
        if np.linalg.cond(B @ B.T) > 1e6:
            continue
        nu = rng.standard_normal(m) * ns
        u0 = np.linalg.lstsq(B, nu, rcond=None)[0]  # where an unbounded method would go
        if bounded:
            width = np.abs(u0) + 1e-3
            thrusts = shape is None and _thrust_inputs(loop)
            if thrusts:
                lo = rng.uniform(0.0, 1.0, n) * width
            else:
                lo = -rng.uniform(0.0, 1.5, n) * width
            hi = lo + rng.uniform(0.2, 2.0, n) * width
            open_ = rng.random((2, n)) < 0.2
            lo = np.where(open_[0] & (not thrusts), -np.inf, lo)
            hi = np.where(open_[1], np.inf, hi)
            # u_pref inside the box (an infinite side replaced by a finite stand-in)
            a = np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi, u0) - width)
            b = np.where(np.isfinite(hi), hi, a + 2 * width)
            up = a + rng.random(n) * (b - a)
        else:
            lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
            up = rng.standard_normal(n) * np.abs(u0)
        out.append(_problem(B, nu, lo, hi, up))
    return out


def degenerate_problems(loop: str, case: str, shape: tuple[int, int] | None = None) -> list:
    """The degenerate problems of one case (see :data:`DEGENERATE_CASES`) in ``loop``'s shape
    (or in an m x n ``shape``).

    ``singular-B``: a rank-one and a zero ``B``, with ``nu`` in and off its range, bounded
    and not; ``nonfinite-nu``: NaN or infinite ``nu``; ``nonfinite-B``: a NaN or infinite
    entry of ``B``; ``empty-box``: ``lo > hi`` on one input.
    """
    n, cs, ns = _shape(loop, shape)
    m = 2 if shape is None else shape[0]
    inf = np.inf
    if shape is None:
        a = np.array([1.0, 2.0])
        b = np.array([1.0, -0.5, 0.25])[:n] * cs
        good = np.array([[1.0, 0.3, -0.4], [0.2, 1.0, 0.5]])[:, :n] * cs
        off = np.array([1.0, -1.0])
    else:
        a = np.arange(1.0, m + 1.0)
        b = np.cos(np.arange(n))
        good = np.eye(m, n) + 0.3 * np.sin(np.add.outer(np.arange(m), 2 * np.arange(n)))
        off = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)  # not along a: off the range
    thrusts = shape is None and _thrust_inputs(loop)
    box = (np.zeros(n), np.full(n, 1e4)) if thrusts else (np.full(n, -50.0), np.full(n, 50.0))
    free = (np.zeros(n), np.full(n, inf)) if thrusts else (np.full(n, -inf), np.full(n, inf))
    up = np.full(n, 100.0) if thrusts else np.zeros(n)
    cases: dict[str, list] = {"singular-B": [], "nonfinite-nu": [], "nonfinite-B": [],
                              "empty-box": []}
    for B in (np.outer(a, b), np.zeros((m, n))):
        for nu in (ns * a / np.linalg.norm(a), ns * off):
            for lo, hi in (box, free):
                cases["singular-B"].append(_problem(B, nu, lo, hi, up))
    for bad in ([np.nan, 1.0], [inf, 1.0], [1.0, -inf], [np.nan, np.nan]):
        nu = np.ones(m)
        nu[:min(2, m)] = bad[:min(2, m)]
        cases["nonfinite-nu"].append(_problem(good, nu, *box, up))
    first = np.zeros(m)
    first[0] = ns
    for val in (np.nan, inf):
        for idx in ((0, 0), (m - 1, n - 1)):
            B = good.copy()
            B[idx] = val
            cases["nonfinite-B"].append(_problem(B, first, *box, up))
    lo, hi = box[0].copy(), box[1].copy()
    lo[0], hi[0] = 10.0, 5.0
    cases["empty-box"].append(_problem(good, ns * off, lo, hi, np.clip(up, lo, hi)))
    try:
        return cases[case]
    except KeyError:
        raise ValueError(f"unknown case {case!r}; accepted: {', '.join(DEGENERATE_CASES)}"
                         ) from None


def _describe(p) -> str:
    with np.printoptions(precision=4, suppress=False):
        return f"B = {p.B.tolist()}, nu = {p.nu.tolist()}, lo = {p.lo.tolist()}, hi = " \
               f"{p.hi.tolist()}"


def _call(alloc, p):
    res = alloc.allocate(p)
    u = np.asarray(getattr(res, "u", None), dtype=float)
    return res, u, int(res.status)


def assert_allocates_finite(allocator, problems: Iterable, nonfinite_input: bool = False
                            ) -> None:
    """Assert ``allocate()`` returns finite ``u`` of shape (n,) and a valid status on each
    problem; with ``nonfinite_input`` the status must also say so (``fallback``,
    ``singular`` or ``nonfinite``), since nothing computed from a NaN is a solution.

    ``allocator`` is an Allocator instance (or class, or registered name).
    """
    alloc = resolve_allocator(allocator).make()
    names = _status_names()
    bad = []
    problems = list(problems)
    for k, p in enumerate(problems):
        res, u, st = _call(alloc, p)
        n = p.B.shape[1]
        if u.shape != (n,):
            bad.append(f"problem {k}: u has shape {u.shape}, expected ({n},); {_describe(p)}")
        elif not np.all(np.isfinite(u)):
            bad.append(f"problem {k}: u = {u.tolist()} is not finite (status "
                       f"{names[st] if 0 <= st < len(names) else st}); {_describe(p)}")
        elif not 0 <= st < len(names):
            bad.append(f"problem {k}: status {st} is not one of {', '.join(names)}; "
                       f"{_describe(p)}")
        elif nonfinite_input and names[st] not in _NONFINITE_OK:
            bad.append(f"problem {k}: status {names[st]!r} on a non-finite input (expected "
                       f"{', '.join(_NONFINITE_OK)}); u = {u.tolist()}; {_describe(p)}")
    if bad:
        raise AssertionError(f"{_who(alloc)}: {len(bad)} of {len(problems)} problems:\n  "
                             + "\n  ".join(bad[:5]) + ("\n  ..." if len(bad) > 5 else ""))


def assert_allocates_within_bounds(allocator, problems: Iterable, rtol: float = 1e-6,
                                   atol: float = 1e-9) -> None:
    """Assert ``lo - tol <= u <= hi + tol`` (tol = ``atol + rtol |bound|``) on each problem."""
    alloc = resolve_allocator(allocator).make()
    bad = []
    problems = list(problems)
    worst = 0.0
    for k, p in enumerate(problems):
        _, u, _ = _call(alloc, p)
        with np.errstate(invalid="ignore"):
            below = (p.lo - u) - (atol + rtol * np.abs(p.lo))
            above = (u - p.hi) - (atol + rtol * np.abs(p.hi))
        over = np.where(np.isnan(u), np.inf, np.maximum(np.nan_to_num(below, nan=-np.inf),
                                                        np.nan_to_num(above, nan=-np.inf)))
        if np.any(over > 0):
            j = int(np.argmax(over))
            side, bound = ("below lo", p.lo[j]) if below[j] > above[j] else ("above hi", p.hi[j])
            worst = max(worst, float(over[j]))
            bad.append(f"problem {k}: u[{j}] = {u[j]:.6g} is {side} = {bound:.6g} by "
                       f"{abs(u[j] - bound):.3g}")
    if bad:
        raise AssertionError(f"{_who(alloc)} claims to honour the limits but leaves the "
                             f"bounds on {len(bad)} of {len(problems)} random problems:\n  "
                             + "\n  ".join(bad[:5]) + ("\n  ..." if len(bad) > 5 else ""))


def _who(alloc) -> str:
    return getattr(alloc, "name", "") or type(alloc).__name__


# --- the conformance battery --------------------------------------------------------------

def ellipse_scenario(loop: str):
    """``loop``'s built-in scenario flying the reference of the built-in ``ellipse``, or
    None where this tiltalloc has no scenario ``ellipse``."""
    import copy

    from tiltalloc.alloc import ConfigError, Scenario, load_scenario

    try:
        ell = load_scenario(ELLIPSE)
    except ConfigError:
        return None
    if ell.loop.name == loop:
        return ell
    ref = {k: v for k, v in ell.flat().items() if k.startswith("reference.")}
    sc = load_scenario(CIRCLE_SCENARIOS[loop]).with_overrides(ref)
    data = copy.deepcopy(sc.data)
    data["name"] = f"{ELLIPSE}-{loop}"
    return Scenario(data, sc.overrides)


def _key_available(key: str, value: Any) -> bool:
    from tiltalloc.alloc import ConfigError, load_scenario

    try:
        load_scenario("fl3").with_overrides({key: value})
    except ConfigError as exc:
        if "unknown key" in str(exc):
            return False
        raise
    return True


class Conformance:
    """The conformance battery as a pytest test class; use :func:`conformance` to make one.

    A subclass sets ``target`` (what :func:`resolve_allocator` returns) and the number of
    random ``starts``; every ``test_*`` method is one check, parametrised over the loops
    the method applies to by :meth:`pytest_generate_tests`.
    """

    __test__ = False  # the base is no test; its subclasses are (see __init_subclass__)
    target: _Target | None = None
    starts: int = STARTS
    seed: int = 0

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if "__test__" not in cls.__dict__:
            cls.__test__ = True
        cls._runs = {}

    # parametrisation: which loops (and cases) each check runs on
    def pytest_generate_tests(self, metafunc):
        target = type(self).target
        if target is None or "loop" not in metafunc.fixturenames:
            return
        name = metafunc.function.__name__
        loops = [lp for lp in ("fl3", "gait", "fl4") if lp in target.loops]
        if name == "test_holds_split":
            loops = [lp for lp in loops if lp in SPLIT_LOOPS]
        if "case" in metafunc.fixturenames:
            metafunc.parametrize(("loop", "case"), [(lp, c) for lp in loops
                                                    for c in DEGENERATE_CASES],
                                 ids=[f"{lp}-{c}" for lp in loops for c in DEGENERATE_CASES])
        elif "sign" in metafunc.fixturenames:
            metafunc.parametrize(("loop", "sign"), [(lp, s) for lp in loops for s in (1, -1)],
                                 ids=[f"{lp}-mass{'+' if s > 0 else '-'}"
                                      f"{100 * MASS_MISMATCH:g}%" for lp in loops
                                      for s in (1, -1)])
        else:
            metafunc.parametrize("loop", loops)

    # shared runs (the same run serves several checks)
    def _run(self, scenario, overrides: dict[str, Any] | None = None):
        key = (getattr(scenario, "name", scenario),
               tuple(sorted((overrides or {}).items(), key=str)))
        runs = type(self)._runs
        if key not in runs:
            runs[key] = _run(scenario, type(self).target.make(scenario), overrides)
        return runs[key]

    def _claim(self, what: str) -> None:
        import pytest

        t = type(self).target
        if not getattr(t, what):
            pytest.skip(f"{t.label} does not claim {what} (set {what} = True on the class "
                        "to have it checked)")

    # -- tracking ----------------------------------------------------------------------
    def test_tracks_circle(self, loop):
        res = self._run(CIRCLE_SCENARIOS[loop])
        assert_no_nonfinite(res)
        assert_tracks(res)

    def test_tracks_ellipse(self, loop):
        import pytest

        sc = ellipse_scenario(loop)
        if sc is None:
            pytest.skip(f"scenario {ELLIPSE!r} not available")
        res = self._run(sc)
        assert_no_nonfinite(res)
        assert_tracks(res)

    def test_converges_from_random_starts(self, loop):
        cls = type(self)
        assert_converges_from(CIRCLE_SCENARIOS[loop], cls.target, cls.starts, cls.seed)

    def test_tracks_under_mass_mismatch(self, loop, sign):
        import pytest

        from tiltalloc.alloc import load_scenario

        mass = float(load_scenario(CIRCLE_SCENARIOS[loop]).get("vehicle.mass"))
        plant = mass * (1.0 + sign * MASS_MISMATCH)
        if not _key_available("plant.mass", plant):
            pytest.skip("scenario key 'plant.mass' not available (no realism keys)")
        res = self._run(CIRCLE_SCENARIOS[loop], {"plant.mass": plant})
        assert_no_nonfinite(res)
        assert_tracks(res, tol=MISMATCH_TOL)

    # -- finite output -----------------------------------------------------------------
    # (a method that claims ``any_shape`` gets the GENERAL_SHAPES' problems too, in its
    # first loop's items)
    def _general(self, loop) -> tuple[tuple[int, int], ...]:
        t = type(self).target
        return GENERAL_SHAPES if t.any_shape and loop == t.loops[0] else ()

    def test_finite_on_random_problems(self, loop):
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        assert_allocates_finite(alloc, random_problems(loop, seed=1))
        assert_allocates_finite(alloc, random_problems(loop, seed=2, bounded=False))
        for shape in self._general(loop):
            for seed, bounded in ((1, True), (2, False)):
                assert_allocates_finite(alloc, random_problems(
                    loop, N_GENERAL_PROBLEMS, seed, bounded, shape=shape))

    def test_finite_on_degenerate_problems(self, loop, case):
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        for shape in (None, *self._general(loop)):
            assert_allocates_finite(alloc, degenerate_problems(loop, case, shape),
                                    nonfinite_input=case.startswith("nonfinite"))

    # -- claims ------------------------------------------------------------------------
    def test_respects_bounds_on_random_problems(self, loop):
        self._claim("honours_limits")
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        assert_allocates_within_bounds(alloc, random_problems(loop, seed=3))
        for shape in self._general(loop):
            assert_allocates_within_bounds(alloc, random_problems(
                loop, N_GENERAL_PROBLEMS, 3, shape=shape))

    def test_respects_limits_in_loop(self, loop):
        self._claim("honours_limits")
        res = self._run(CIRCLE_SCENARIOS[loop], LIMIT_OVERRIDES[loop])
        assert_respects_limits(res)

    def test_holds_split(self, loop):
        self._claim("holds_split")
        res = self._run(CIRCLE_SCENARIOS[loop])
        assert_holds_split(res)


def conformance(allocator, *, options: dict[str, Any] | None = None, starts: int = STARTS,
                seed: int = 0, name: str | None = None) -> type:
    """The conformance battery for one allocator, as a pytest test class.

    Assign it at module level in a test file, where pytest collects it::

        TestMyAllocator = conformance(MyAllocator)

    Parameters
    ----------
    allocator : Allocator subclass, instance or registered name
    options : dict, optional
        Keyword options for the class (or name) when an instance is made.
    starts, seed : int
        Random starts per loop, and their seed.
    name : str, optional
        The class's ``__name__`` (default ``TestConformance_<label>``).

    Returns
    -------
    type
        A subclass of :class:`Conformance`: one test item per check and loop.
    """
    target = resolve_allocator(allocator, options)
    label = re.sub(r"\W", "_", target.label)
    cls = type(name or f"TestConformance_{label}", (Conformance,),
               {"target": target, "starts": int(starts), "seed": int(seed),
                "__module__": __name__,
                "__doc__": f"The conformance battery on {target.label} (claims: honours_limits="
                           f"{target.honours_limits}, holds_split={target.holds_split})."})
    return cls


def _split_spec(spec: str) -> tuple[str | None, str]:
    mod, sep, attr = spec.partition(":")
    return (mod, attr) if sep else (None, spec)


def load_spec(spec: str, search: Sequence[str] = ()) -> Any:
    """The allocator a ``--tiltalloc-allocator`` value names: ``NAME`` (registered),
    ``package.module:Class`` or ``package.module:NAME`` (a name that module registers).

    Raises
    ------
    ValueError
        With one line saying what is wrong and what is accepted.
    """
    import importlib
    import sys

    from tiltalloc.alloc.allocators import Allocator, available_allocators

    mod_name, attr = _split_spec(spec.strip())
    if not attr or (mod_name is not None and not mod_name):
        raise ValueError("empty module or name")
    if mod_name is not None:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not mod_name.startswith(exc.name):
                raise
            extra = [p for p in search if p not in sys.path]
            if not extra:
                raise ValueError(f"cannot import module {mod_name!r}") from None
            sys.path[:0] = extra  # the rootdir / invocation directory, as conftest files get
            try:
                mod = importlib.import_module(mod_name)
            except ModuleNotFoundError:
                raise ValueError(f"cannot import module {mod_name!r}") from None
        obj = getattr(mod, attr, None)
        if obj is None:
            if attr in available_allocators():
                return attr
            raise ValueError(f"module {mod_name!r} has no attribute {attr!r}, nor is {attr!r} "
                             "a registered allocator name")
        if isinstance(obj, Allocator) or (isinstance(obj, type) and issubclass(obj, Allocator)):
            return obj
        raise ValueError(f"{mod_name}:{attr} is a {type(obj).__name__}, not an Allocator "
                         "subclass or instance")
    if attr not in available_allocators():
        raise ValueError(f"unknown allocator {attr!r}; registered: "
                         f"{', '.join(available_allocators())}")
    return attr
