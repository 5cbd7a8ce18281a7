"""Assertions on a run, an analysis and an allocator's raw output: each raises an
``AssertionError`` whose message gives the numbers (what was measured, the bound, when)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from tiltalloc.alloc import load_scenario
from tiltalloc.alloc.engine import execute
from tiltalloc.alloc.status import Status

from .problems import random_starts
from .targets import resolve_allocator, run
from .thresholds import (
    DURATION,
    NONFINITE_OK,
    SPLIT_MAX_ANGLE,
    START_POSITION,
    START_VELOCITY,
    STARTS,
    TRACK_AFTER,
    TRACK_TOL,
)

__all__ = ["assert_tracks", "assert_respects_limits", "assert_holds_split",
           "assert_no_nonfinite", "assert_converges_from", "assert_certified",
           "assert_allocates_finite", "assert_allocates_within_bounds"]


def _status_names() -> tuple[str, ...]:
    """Labels of the statuses an allocation may return, indexed by code (OK .. NONFINITE)."""
    return tuple(st.label for st in Status if st <= Status.NONFINITE)


def _label(result) -> str:
    return f"{result.scenario.name} + {result.allocator}"


def _t_of(result, i: int) -> float:
    return float(result["t"][i])


def _stopped(result) -> str:
    return (f"{_label(result)}: the run stopped at t = {result.stop_time:.4g} s "
            f"({result.status}): {result.message}")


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


def _one_start(i: int, scenario, allocator, overrides: dict[str, Any], duration: float,
               after: float) -> tuple[int, dict[str, Any]]:
    """Random start ``i``: the numbers :func:`assert_converges_from` judges (a task of the
    sweep engine, so module-level and importable by reference)."""
    res = run(scenario, allocator, overrides, duration)
    t, err = res["t"], res["err"]
    win = t >= after
    e = float(np.max(err[win])) if res.ok and np.any(win) else math.inf
    return i, {"overrides": overrides, "status": str(res.status), "stop_time": res.stop_time,
               "max_error": e, "final_error": float(err[-1])}


def _run_starts(sc, target, draws, duration: float, after: float,
                scheduler: str | None) -> list[dict[str, Any]]:
    tasks = [(i, sc, target.make(sc), ov, duration, after) for i, ov in enumerate(draws)]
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
    engine (``tiltalloc.alloc.engine.execute``): in this process, or on the Dask
    cluster at ``scheduler``.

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
        A Dask scheduler address (``tcp://HOST:PORT``) to run the starts on; needs an
        allocator the workers can import.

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
        elif nonfinite_input and names[st] not in NONFINITE_OK:
            bad.append(f"problem {k}: status {names[st]!r} on a non-finite input (expected "
                       f"{', '.join(NONFINITE_OK)}); u = {u.tolist()}; {_describe(p)}")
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
