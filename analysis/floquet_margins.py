"""Margins on the periodic orbit: sampling and delay, motor lag, per-actuator gains.

All are small-perturbation statements about the orbit of
:func:`tiltalloc.analysis.floquet.floquet_analysis`, made from the loop linearised along it
and split at the actuators (:mod:`.floquet_orbitlin`, planar and 3-D): the plant
``y' = A_p(t) y + B_p(t) du`` with the inputs held at the orbit's, and the control law
``du = K(t) y``, at the Gauss nodes of the Magnus steps.
Each boundary is where a multiplier of the perturbed periodic loop leaves the unit
circle; the null-space multipliers of a neutral or drifting orbit (pinv) are set aside by
matching them to the unperturbed orbit's (they are what a perturbation does not destabilise).

- **sampled loop and delay** (``controller.rate``, ``controller.delay``): zero-order hold of
  the plant over each sample (the plant's matrices at the sample's middle), the law applied
  ``k`` samples late through a chain of unit delays; the multipliers are those of the product
  of the samples' maps over one period.  The rate is rounded to a whole number of samples
  per period (the sampled loop is periodic only then), except on the circle, where the loop
  is autonomous in the rotating frame and every sample's map is the same: there the exact
  ``1/rate``, as :mod:`.sampled` does.
- **motor lag**: ``1/(tau s + 1)`` on each propeller input (3-D: each rotor's w'), the tilt
  unlagged.  The boundary is the counted multipliers'; the set-aside null-space ones are
  reported beside it: pinv's leave the unit circle with any lag on the 3-D loop (1.01 at
  2 ms, 1.11 at 20 ms on tiltrotor), which the line says.
- **gain margins**, form 1 (today's): the deviation from the orbit's input scaled by g on one
  actuator (``du_i -> g du_i``); the interval of g around 1 with the loop stable.  Form 2
  (``u_i -> g u_i``, a real actuator gain error, which moves the orbit):
  :func:`whole_input_gains` shoots the orbit again at each g, warm-started from the nearest
  stable g's orbit, with coarse tolerances (a verdict, not a multiplier): each side is
  scanned at 2 and 4 (1/2, 1/4), the first loss refined by 3 bisections in log g.

Each boundary is also simulated from the scenario's start, its two sides, and both results
are printed: from the paper's start the loop can diverge well inside the orbit's boundary.
The delay, rate and motor lag by the compiled simulator with those keys; the whole input by
solve_ivp on the loop's own field with ``u_i -> g u_i`` (no scenario key scales an input).

:func:`stability_verdict`: stable or not on the orbit at the scenario's own
``controller.rate``, ``controller.delay`` and ``motor.time_constant`` together, with the
margin to each boundary (the sampled loop with the lag's states in its ZOH).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.simulator import simulate

from .boundary import first_loss, lowest_stable
from .floquet import StiffLoop, _integrate, _labelled, floquet_analysis, monodromy_along
from .floquet import propagate as _propagate
from .floquet_orbitlin import MARGINAL, OrbitLinearisation, linearise

__all__ = ["OrbitLinearisation", "orbit_margins", "largest_stable_delay", "lowest_stable_rate",
           "motor_lag_boundary", "sampled_lag_boundary", "gain_interval",
           "whole_input_gain_interval", "floquet_with_margins", "whole_input_gains",
           "whole_input_from_start", "stability_verdict", "combination", "input_names",
           "MARGINAL"]

MARGIN_KINDS = ("delay_and_rate", "motor_lag", "gain_deviation", "gain_whole_input")
#: the 3-D margins each checked against simulations from near the orbit (nonlinear field,
#: solve_ivp; not this module's code) on tiltrotor with pinv and nullspace
CHECKED_3D = {
    "delay_and_rate": "tests/test_floquet_margins3d.py::"
                      "test_3d_delay_boundary_holds_in_a_sampled_simulation_from_near_the_orbit",
    "motor_lag": "tests/test_floquet_margins3d.py::"
                 "test_3d_motor_lag_boundary_holds_in_a_simulation_from_near_the_orbit",
    "gain_deviation": "tests/test_floquet_margins3d.py::"
                      "test_3d_gain_on_the_deviation_holds_in_simulation_from_near_the_orbit",
}

#: (allocator or None: any, kind) a simulation contradicts or cannot confirm, and why
UNCONFIRMED_3D = {
    (None, "gain_whole_input"): "from near the last stable g's moved orbit, the run at the "
                                "g where the scan lost the orbit does not grow "
                                "(tests/test_floquet_margins3d.py, xfail)",
    ("pinv", "motor_lag"): "the tau boundary is the tracking's: pinv's null space is "
                           "unstable with any lag on the orbit, and the lagged run from near "
                           "the orbit loses it well inside the boundary",
}


def largest_stable_delay(lin: OrbitLinearisation, rate: float, k_max: int = 64,
                         tau: float = 0.0) -> int | None:
    """Largest delay [samples] at ``rate`` (motor lag ``tau``) with the sampled loop stable
    (-1: unstable with none; None: stable up to ``k_max``).  Doubling, then bisection
    (stability assumed to be lost once, as a delay does)."""
    def ok(k):
        return lin.sampled_stable(rate, k, tau)

    if not ok(0):
        return -1
    k = 1
    while k <= k_max and ok(k):
        k *= 2
    if k > k_max:
        if ok(k_max):
            return None
        k = k_max
    good, bad = k // 2, k
    while bad - good > 1:
        mid = (good + bad) // 2
        if ok(mid):
            good = mid
        else:
            bad = mid
    return good


def lowest_stable_rate(lin: OrbitLinearisation, rel: float = 1e-3, delay: int = 0,
                       tau: float = 0.0) -> float:
    """Lowest rate [Hz] with the sampled loop stable (``delay`` samples late, motor lag
    ``tau``), as :mod:`.sampled` scans it (off the circle up to 500 Hz: a product of
    rate x period samples per evaluation)."""
    grid = np.geomspace(0.01, 1e4 if lin.autonomous else 500.0, 40)
    return lowest_stable(lambda f: lin.sampled_stable(f, delay, tau), grid, rel)


def motor_lag_boundary(lin: OrbitLinearisation, rel: float = 1e-4) -> float:
    """The smallest motor time constant [s] at which the continuous loop loses stability
    on the orbit (inf: none below 10 s), scanned from 0.1 ms (periodic systems: from
    :attr:`~.floquet_orbitlin.OrbitLinearisation.lag_floor`, ~5 ms, the integrator's
    sub-step cap; 0 when unstable there)."""
    return first_loss(lin.lag_stable, np.geomspace(max(1e-4, lin.lag_floor), 10.0, 60), rel)


def sampled_lag_boundary(lin: OrbitLinearisation, rate: float, delay: int = 0,
                         rel: float = 1e-2) -> float:
    """The same at ``rate`` [Hz] with ``delay`` samples (coarser: each evaluation is a
    product of rate x period samples)."""
    return first_loss(lambda tau: lin.sampled_stable(rate, delay, tau),
                      np.geomspace(1e-3, 10.0, 13), rel)


def gain_interval(lin: OrbitLinearisation, i: int, rel: float = 1e-4) -> tuple[float, float]:
    """(lower, upper) gain on the deviation of input i with the loop stable around g = 1."""
    if not lin.gain_stable(i, 1.0):
        return (math.nan, math.nan)
    up = first_loss(lambda g: lin.gain_stable(i, g), np.geomspace(1.0, 1e3, 25), rel)
    lo = first_loss(lambda g: lin.gain_stable(i, 1.0 / g), np.geomspace(1.0, 1e3, 25), rel)
    return (0.0 if math.isinf(lo) else 1.0 / lo, up)


WHOLE_RTOL = 1e-8     # the moved orbits' integration: a stability verdict, not a multiplier
WHOLE_TOL = 1e-7      # their shooting residual (system.norm)
WHOLE_G_MAX = 4.0     # the whole-input scan's reach (and 1/4 below)
WHOLE_EVALS = 40000   # field evaluations per period before a moved orbit counts as lost
WHOLE_STEPS = 16      # Magnus steps of their monodromy (the tracking poles need h |lambda| << 1)


class _Lost(Exception):
    """No periodic orbit at this gain (the shooting diverged or did not contract)."""


def _moved_orbit(system, G: np.ndarray, x0: np.ndarray, Mt: np.ndarray, isolated: bool
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """The orbit of the loop with the whole input scaled by ``G``, shot from ``x0`` (the
    previous gain's orbit): the frozen loop's period map iterated, then, where the orbit is
    isolated (null space inside the unit circle), Newton on the true map with ``Mt - I``
    (the previous gain's tangent monodromy) as its Jacobian.  Returns the orbit's start, its
    tangent monodromy (coarse: WHOLE_STEPS Magnus steps) and the largest tracking |mu|."""

    T = system.period
    system.gain, system.var_order = G, 2
    # a loop driven into a singularity stalls solve_ivp on ever smaller steps (minutes):
    # the integration's evaluation budget (floquet.FIELD_EVALS), tighter here, ends that run
    # as a loss instead
    budget_evals = getattr(system, "whole_evals", WHOLE_EVALS)
    system.field_evals = budget_evals
    try:
        with np.errstate(all="ignore"):
            x, res, prev, rising = x0.copy(), math.inf, math.inf, 0
            for _ in range(40):  # contracts at the tracking multipliers' rate
                xT, _ = _propagate(system, x, 0.0, T, frozen=True, rtol=WHOLE_RTOL)
                r = system.residual(xT, x)
                prev, res = res, system.norm(r)
                # a non-normal map may grow the residual for a few periods before it shrinks
                rising = rising + 1 if res > 0.9 * prev else 0
                if not math.isfinite(res) or res > 1e3 or rising > 4:
                    raise _Lost(f"no periodic orbit (shooting residual {res:.3g}, rising)")
                x = system.wrap(system.retract(x, r))
                if res < WHOLE_TOL:
                    break
            if isolated:
                A = Mt - np.eye(len(Mt))
                for _ in range(12):
                    xT, _ = _propagate(system, x, 0.0, T, rtol=WHOLE_RTOL)
                    r = system.residual(xT, x)
                    res = system.norm(r)
                    if not math.isfinite(res) or res > 1e3:
                        raise _Lost(f"Newton on the period map diverged ({res:.3g})")
                    if res < WHOLE_TOL:
                        break
                    x = system.wrap(system.retract(x, -np.linalg.lstsq(A, r, rcond=None)[0]))
            if res > 1e-4:
                raise _Lost(f"no periodic orbit (shooting residual {res:.3g})")
            sol = _integrate(system, x, 0.0, T, not isolated, WHOLE_RTOL, True)
            M = monodromy_along(system, sol, 0.0, T,
                                getattr(system, "whole_steps", WHOLE_STEPS))
            if not np.all(np.isfinite(M)):
                raise _Lost("the linearisation along the orbit overflowed")
            mu, lab, _, Mt2, _ = _labelled(system, M, x)
    except StiffLoop:
        raise _Lost(f"no periodic orbit (the integration stalled: over {budget_evals} "
                    "field evaluations in one period)") from None
    except (ConfigError, np.linalg.LinAlgError) as exc:
        raise _Lost(f"no periodic orbit ({exc})") from None
    finally:
        system.gain, system.var_order = None, 4
        del system.field_evals  # the integration's own budget again
    tr = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb == "tracking"]
    nul = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb != "tracking"]
    # an isolated orbit's null space counts too: it must keep contracting
    top = max(tr + (nul if isolated else []))
    return x, Mt2, float(top)


def whole_input_gains(res, i: int, g_max: float | None = None, scan: int = 2,
                      halvings: int = 3
                      ) -> dict[str, Any]:
    """The whole-input gain margin of actuator ``i`` on the orbit of ``res`` (a
    :class:`~.floquet.FloquetResult`, planar or 3-D): ``u_i -> g u_i`` between the
    allocator and the plant, which moves the orbit, so it is shot again at each g,
    warm-started from the nearest stable g's orbit (a few periods each; coarse tolerances, WHOLE_*).

    Stable at g: the orbit is found and every tracking multiplier (and, where the orbit is
    isolated, every null-space one) is inside the unit circle.  Each side scanned outwards
    on ``scan`` log-spaced gains up to ``g_max`` (1/``g_max``), the first loss refined by
    ``halvings`` bisections in log g: the edge is known to within a factor
    ``(g_max^(1/scan))^(2^-halvings)``.

    Returns
    -------
    dict
        ``input``, ``shootings``; per side (``lower``, ``upper``): the last stable g (None:
        stable over the whole scan, then ``<side>_scanned_to``), ``<side>_unstable_at`` and
        ``<side>_why`` where it was lost, ``<side>_top_multiplier`` (largest counted |mu|
        at the last stable g) and ``<side>_orbit_start`` (that orbit's start).
    """
    g_max = WHOLE_G_MAX if g_max is None else g_max
    system = res.system
    names = input_names(system)
    m = len(names)
    isolated = not res.frozen
    base = (res.orbit_start, res.monodromy)
    out: dict[str, Any] = {"input": names[i], "shootings": 0}
    for side, sign in (("upper", 1.0), ("lower", -1.0)):
        grid = np.geomspace(1.0, g_max, scan + 1)[1:] ** sign
        good, warm, bad, why = 1.0, base, None, ""

        def at(g, warm):
            G = np.ones(m)
            G[i] = g
            out["shootings"] += 1
            x, Mt, top = _moved_orbit(system, G, warm[0], warm[1], isolated)
            if top >= 1.0:
                raise _Lost(f"largest multiplier |mu| = {top:.4g}")
            return (x, Mt), top

        for g in grid:
            try:
                warm, top = at(float(g), warm)
                good = float(g)
                out[side + "_orbit_start"] = warm[0].tolist()
                out[side + "_top_multiplier"] = top
            except _Lost as exc:
                bad, why = float(g), str(exc)
                break
        if bad is None:
            out[side] = None  # stable over the whole scan: beyond g_max (1/g_max)
            out[side + "_scanned_to"] = good
            continue
        for _ in range(halvings):
            mid = math.sqrt(good * bad)
            try:
                warm, top = at(mid, warm)
                good = mid
                out[side + "_orbit_start"] = warm[0].tolist()
                out[side + "_top_multiplier"] = top
            except _Lost as exc:
                bad, why = mid, str(exc)
        out[side] = good
        out[side + "_unstable_at"] = bad
        out[side + "_why"] = why
    return out


def _edge(w: dict[str, Any], side: str) -> str:
    """One edge of a whole-input interval: the last stable g and where it was lost."""
    if w[side] is None:
        return f"{w[side + '_scanned_to']:.4g} (scan's end, stable)"
    return f"{w[side]:.4g} (lost at {w[side + '_unstable_at']:.4g}: {w[side + '_why']})"


def input_names(system) -> list[str]:
    """The loop's inputs, in the allocator's order (3-D: w' per rotor, then alpha')."""
    names = getattr(system, "input_names", None)
    return list(system.loop.input_names if names is None else names)


def combination(rate: float, delay: int, tau: float) -> str:
    """The realism a scenario runs with, in words: ``50 Hz, 1 sample delay, 50 ms motors``."""
    r = f"{rate:g} Hz" if rate > 0 else "continuous controller"
    d = ("no delay" if delay == 0 else f"{delay} sample delay" if delay == 1
         else f"{delay} samples delay")
    m = f"{1000 * tau:g} ms motors" if tau > 0 else "ideal motors"
    return f"{r}, {d}, {m}"


def stability_verdict(res, lin: OrbitLinearisation | None = None) -> dict[str, Any]:
    """Stable or not on the orbit at the scenario's own ``controller.rate``,
    ``controller.delay`` and ``motor.time_constant``, with the margin to each boundary
    taken with the other two held at the scenario's values.

    Parameters
    ----------
    res : FloquetResult
        The orbit (:func:`.floquet.floquet_analysis`), planar or 3-D.
    lin : OrbitLinearisation, optional
        Its linearisation (:func:`.floquet_orbitlin.linearise`), made when not given.

    Returns
    -------
    dict
        ``combination`` (the words), ``rate_Hz``, ``delay_samples``, ``motor_time_constant_s``,
        ``stable`` (bool, on the orbit), the boundaries at the combination
        (``largest_stable_delay_samples``, ``lowest_stable_rate_Hz``,
        ``motor_lag_boundary_s``; None where they do not apply: a continuous controller has
        no samples), the margins (``delay_margin_samples``: boundary less the scenario's;
        ``rate_margin_factor``: rate / lowest rate; ``motor_lag_margin_factor``: boundary /
        tau, inf without a lag) and ``line``, the one line analyze prints.
    """
    orig = res.system.original
    rate = float(orig.get("controller.rate"))
    delay = int(orig.get("controller.delay"))
    tau = float(orig.get("motor.time_constant"))
    lin = linearise(res) if lin is None else lin
    out: dict[str, Any] = {"combination": combination(rate, delay, tau), "rate_Hz": rate,
                           "delay_samples": delay, "motor_time_constant_s": tau,
                           "largest_stable_delay_samples": None,
                           "lowest_stable_rate_Hz": None}
    if rate > 0:
        stable = lin.sampled_stable(rate, delay, tau)
        k = largest_stable_delay(lin, rate, k_max=max(64, 2 * delay), tau=tau)
        f = lowest_stable_rate(lin, rel=1e-2, delay=delay, tau=tau)
        t = sampled_lag_boundary(lin, rate, delay)
        out.update(largest_stable_delay_samples=k, lowest_stable_rate_Hz=f)
        out["delay_margin_samples"] = (None if k is None else k - delay)
        out["rate_margin_factor"] = rate / f if f > 0 else math.inf
    else:
        stable = lin.lag_stable(tau) if tau > 0 else lin.stable(
            lin.monodromy(lin.closed()), lin.T)
        t = motor_lag_boundary(lin, rel=1e-3)
    out["stable"] = bool(stable)
    out["motor_lag_boundary_s"] = t
    out["motor_lag_margin_factor"] = t / tau if tau > 0 else math.inf
    parts = []
    if rate > 0:
        k = out["largest_stable_delay_samples"]
        parts.append("delay " + ("beyond 64 samples" if k is None else
                                 f"{k - delay:+d} samples (boundary {k})" if k >= 0 else
                                 "unstable at any delay"))
        f = out["lowest_stable_rate_Hz"]
        parts.append(f"rate x{rate / f:.3g} (lowest {f:.4g} Hz)" if math.isfinite(f) and f > 0
                     else "rate: unstable at every rate" if math.isinf(f)
                     else "rate: stable down to 0.01 Hz")
    tt = ("no lag boundary below 10 s" if math.isinf(t) else f"tau boundary {t:.4g} s"
          + (f" (x{t / tau:.3g})" if tau > 0 else ""))
    parts.append("motor lag " + tt)
    # with drifting null-space coordinates the margins are the frozen orbit's: say so, the
    # drift itself is the Floquet verdict's (an fl3 + pinv read "stable" unqualified)
    frozen = " with its null-space coordinates frozen (they drift)" if getattr(
        res, "drifts", False) else ""
    out["line"] = (f"on the orbit at {out['combination']}{frozen}: "
                   f"{'stable' if stable else 'UNSTABLE'}; margins: {', '.join(parts)}")
    out["scope"] = ("on the orbit, a small-perturbation statement; each margin with the "
                    "other two held at the scenario's values")
    return out


def _simulate_from_start(sc, sets: dict[str, Any], duration: float) -> dict[str, Any]:
    """One run from the scenario's start: its status, when and why it stopped (a run
    that stops says so, e.g. ``singular at t = 3.2 s``), and its final error."""
    try:
        r = simulate(sc.with_overrides({**sets, "sim.duration": duration}))
        s = r.summary()
        return {"set": sets, "status": str(s.get("status")),
                "stop_time": s.get("stop_time"), "message": s.get("message"),
                "final_error": s.get("final_error"), "duration": duration}
    except Exception as exc:  # noqa: BLE001 - a failed check is reported, not fatal
        return {"set": sets, "error": str(exc)}


def _rate_dt(rate: float) -> float:
    """An output step that divides the sample period (at most 1 ms)."""
    return (1.0 / rate) / math.ceil((1.0 / rate) / 0.001 - 1e-9)


def whole_input_from_start(system, i: int, g: float, periods: int | None = None
                           ) -> dict[str, Any]:
    """The loop with ``u_i -> g u_i`` run from the scenario's start (solve_ivp, DOP853,
    rtol 1e-8, on the loop's own field: no scenario key scales an input yet) for the
    transient's periods and 4 more; ``settles`` when the state's change over the last
    period is below 1e-3 (system.norm) and below the one before it."""
    n_per = (system.transient_periods() + 4) if periods is None else periods
    G = np.ones(len(input_names(system)))
    G[i] = g
    T = system.period
    x = system.start()
    steps: list[float] = []
    system.gain = G
    try:
        with np.errstate(all="ignore"):
            for _ in range(n_per):
                sol = solve_ivp(system.field, (0.0, T), x, method="DOP853", rtol=1e-8,
                                atol=1e-8 * system.scale)
                xT = sol.y[:, -1]
                if sol.status != 0 or not np.all(np.isfinite(xT)):
                    return {"g": g, "settles": False, "why": "the run diverged",
                            "periods": len(steps)}
                r = system.norm(system.residual(xT, x))
                steps.append(r)
                if r > 1e6:
                    return {"g": g, "settles": False, "why": "the run diverged",
                            "periods": len(steps)}
                x = system.wrap(system.fold(xT))
    finally:
        system.gain = None
    ok = steps[-1] < 1e-3 and steps[-1] <= steps[-2]
    return {"g": g, "settles": bool(ok), "periods": len(steps),
            "last_period_change": steps[-1],
            "why": "settles onto a periodic motion" if ok else "does not settle"}


def _from_start(res, rate, k, f_lo, tau, whole) -> dict[str, Any]:
    """Each boundary's two sides simulated from the scenario's start."""
    orig = res.system.original
    sim: dict[str, Any] = {}
    dur = max(60.0, 10 * res.period)
    if k is not None and k >= 0:
        sim["delay"] = [_simulate_from_start(orig, {"sim.dt": _rate_dt(rate),
                                                    "controller.rate": rate,
                                                    "controller.delay": kk}, dur)
                        for kk in (k, k + 1)]
    if math.isfinite(f_lo) and f_lo > 0.01:
        sim["rate"] = [_simulate_from_start(orig, {"sim.dt": _rate_dt(ff),
                                                   "controller.rate": ff}, dur)
                       for ff in (1.1 * f_lo, f_lo / 1.1)]
    if math.isfinite(tau) and tau > 0:
        sim["motor_lag"] = [_simulate_from_start(orig, {"motor.time_constant": tt}, dur)
                            for tt in (0.9 * tau, 1.1 * tau)]
    for w in whole or []:
        i = w["index"]
        for side in ("lower", "upper"):
            if w.get(side) is not None:
                sim[f"whole_input {w['input']} {side}"] = [
                    whole_input_from_start(res.system, i, g)
                    for g in (w[side], w[side + "_unstable_at"])]
    return sim


def _sim_text(r: dict[str, Any]) -> str:
    if "g" in r:
        return f"g={r['g']:.4g}: {r['why']}"
    what = ", ".join(f"{a}={b:g}" for a, b in r["set"].items() if a != "sim.dt")
    if "error" in r:
        return f"{what}: failed ({r['error']})"
    st, t = r["status"], r.get("stop_time")
    if t is not None:  # the run stopped or diverged: what and when
        return f"{what}: {st} at t = {t:.3g} s"
    err = r.get("final_error")
    fe = f", final error {err:.3g} m" if isinstance(err, float) and math.isfinite(err) else ""
    return f"{what}: {st} over {r.get('duration', 0):.3g} s{fe}"


def orbit_margins(res, simulate_checks: bool = True, whole_input: bool = True
                  ) -> dict[str, Any]:
    """The margins on the orbit of a :class:`~.floquet.FloquetResult` (module docstring),
    planar or 3-D, with the verdict at the scenario's own combination
    (:func:`stability_verdict`) and each boundary simulated from the scenario's start."""
    sysm = res.system
    orig = sysm.original
    lin = linearise(res)
    rate = float(orig.get("controller.rate")) or 100.0
    rate_src = "controller.rate" if orig.get("controller.rate") else "default 100 Hz"
    k = largest_stable_delay(lin, rate)
    h, n_s = lin.samples(rate)
    f_lo = lowest_stable_rate(lin)
    tau = motor_lag_boundary(lin)
    gains = [dict(zip(("lower", "upper"), gain_interval(lin, i), strict=True),
                  input=lin.input_names[i]) for i in range(lin.m)]
    # the null-space multipliers radius() sets aside, under the lag: pinv's leave the unit
    # circle with any lag (its null space is not fed back), which the tracking margin hides
    null_lag = null_floor = None
    floor = max(1e-4, lin.lag_floor)
    if lin.n_null and 0 < tau < math.inf:
        nm = np.abs(lin.lag_null(0.9 * tau))
        null_lag = float(np.max(nm)) if len(nm) else None
        nf = np.abs(lin.lag_null(floor))
        null_floor = float(np.max(nf)) if len(nf) else None
    whole = None
    if whole_input:
        whole = [{**whole_input_gains(res, i), "index": i} for i in range(lin.m)]
    verdict = stability_verdict(res, lin)
    out: dict[str, Any] = {
        "rate_Hz": rate, "rate_source": rate_src, "sample_period_s": h,
        "samples_per_period": n_s if not lin.autonomous else None,
        "largest_stable_delay_samples": k,
        "largest_stable_delay_s": None if k is None or k < 0 else k * h,
        "scenario_delay_samples": int(orig.get("controller.delay")),
        "lowest_stable_rate_Hz": f_lo,
        "motor_lag_boundary_s": tau, "motor_lag_null_multiplier": null_lag,
        "motor_lag_null_multiplier_at_floor": null_floor, "motor_lag_floor_s": floor,
        "lagged_inputs": [lin.input_names[i] for i in lin.lagged],
        "scenario_motor_time_constant_s": float(orig.get("motor.time_constant")),
        "gain_margins_deviation": gains,
        "gain_margins_whole_input": whole,
        "how": "the loop linearised along the orbit (planar: rotating-frame chart; 3-D: "
               "the scaled state, taken to the tangent space at the orbit's start), split at "
               "the actuators; multipliers of the sampled (ZOH, z^-k delay chain), lagged or "
               "gain-scaled periodic loop; the orbit's neutral null-space multipliers left "
               "out",
        "scope": {
            "delay_and_rate": "on the orbit, a small-perturbation statement",
            "motor_lag": "on the orbit, a small-perturbation statement",
            "gain_deviation": "u = u_orbit + g (u - u_orbit) on one actuator, on the orbit",
            "gain_whole_input": "u -> g u on one actuator (moves the orbit: shot again at "
                                "each g, warm-started from the nearest stable g's orbit), "
                                f"scanned to {WHOLE_G_MAX:g} and 1/{WHOLE_G_MAX:g}, edges to "
                                "a factor of about 1.1",
            "simulated_from_start": "each boundary's two sides run from the scenario's "
                                    "start: the compiled simulator with the realism keys "
                                    "(delay, rate, motor lag); the whole input by solve_ivp "
                                    "on the loop's field with u_i -> g u_i"}}
    out["verdict"] = verdict
    sim = _from_start(res, rate, k, f_lo, tau, whole) if simulate_checks else {}
    out["simulated_from_start"] = sim
    ktxt = ("unstable without delay" if k == -1 else "beyond 64" if k is None
            else f"{k} samples ({1000 * k * h:.1f} ms)")
    pad = " " * 27
    lines = [f"scenario's combination     {verdict['line']}",
             f"margins (on the orbit)     largest stable delay at {rate:g} Hz ({rate_src}): "
             f"{ktxt}; lowest stable rate, no delay: {f_lo:.4g} Hz",
             f"{pad}motor lag (on the orbit): stable for tau < {tau:.4g} s (lag on "
             f"{', '.join(out['lagged_inputs'])})"
             + (f"; the null space is unstable with any lag: |mu| {null_floor:.4g} at "
                f"{1000 * floor:.3g} ms, {null_lag:.4g} at 0.9 x that (the boundary is the "
                "tracking's)" if null_lag and null_floor and null_floor > 1e-3 + float(
                    np.max(np.abs(lin.base_null)))
                else f"; the null space's |mu| at 0.9 x that: {null_lag:.4g} (it grows: the "
                "boundary is the tracking's)" if null_lag and null_lag > 1e-3 + float(
                    np.max(np.abs(lin.base_null))) else "")]
    for g in gains:
        lines.append(f"{pad}gain on the deviation (du -> g du, u* kept; on the orbit) at "
                     f"{g['input']}: {g['lower']:.4g} .. {g['upper']:.4g}")
    for w in whole or []:
        lines.append(f"{pad}gain on the whole input (u -> g u, orbit shot at each g) at "
                     f"{w['input']}: {_edge(w, 'lower')} .. {_edge(w, 'upper')}")
    if whole is None:
        lines.append(f"{pad}gain on the whole input (u -> g u): not run "
                     "(analyze --no-gain-scan)")
    onorbit = {"delay": ktxt, "rate": f"{f_lo:.4g} Hz", "motor_lag": f"tau {tau:.4g} s"}
    for kind, runs in sim.items():
        txt = "; ".join(_sim_text(r) for r in runs)
        if kind.startswith("whole_input"):
            w = next(x for x in whole if kind.split()[1] == x["input"])
            orb = f"g {w[kind.split()[2]]:.4g}"
        else:
            orb = onorbit[kind]
        lines.append(f"simulated from the start   {kind} (on the orbit: {orb}): {txt}")
    if sysm.loop_name == "fl3d":
        # each kind's check against simulation from near the orbit (CHECKED_3D); a kind
        # not there is printed as unconfirmed
        out["checked_by"] = {k: CHECKED_3D[k] for k in MARGIN_KINDS if k in CHECKED_3D}
        out["unconfirmed"] = [k for k in MARGIN_KINDS if k not in CHECKED_3D
                              or (sysm.allocator_name, k) in UNCONFIRMED_3D
                              or (None, k) in UNCONFIRMED_3D]
        out["confirmed"] = not out["unconfirmed"]
        if out["unconfirmed"]:
            why = [UNCONFIRMED_3D.get((sysm.allocator_name, k)) or UNCONFIRMED_3D.get(
                (None, k), "no check against simulation from near the orbit passes yet")
                for k in out["unconfirmed"]]
            out["note"] = "3-D margins unconfirmed: " + "; ".join(
                f"{k} ({w})" for k, w in zip(out["unconfirmed"], why, strict=True))
            lines.append(f"note                       {out['note']}")
    out["lines"] = lines
    return out


def floquet_with_margins(scenario, allocator: str | None = None, whole_input: bool = True):
    """:func:`.floquet.floquet_analysis` with its margins on the orbit
    (:func:`orbit_margins`; ``whole_input=False`` skips the whole-input gain scan).  A
    numerical failure of the margins leaves the orbit's multipliers standing, with the
    reason; bad input and a diverging loop raise."""
    out = floquet_analysis(scenario, allocator)
    try:
        out.margins = orbit_margins(out, whole_input=whole_input)
    except ConfigError:
        raise
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        out.margins = {"error": why, "lines": [f"margins                    failed: {why}"]}
    return out


def whole_input_gain_interval(scenario, allocator: str | None = None, i: int = 0,
                              g_max: float | None = None, halvings: int = 3) -> dict[str, Any]:
    """:func:`whole_input_gains` of actuator ``i`` of a scenario (its orbit shot first;
    planar and 3-D)."""
    return whole_input_gains(floquet_analysis(scenario, allocator), i, g_max=g_max,
                             halvings=halvings)
