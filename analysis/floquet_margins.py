"""Margins on the periodic orbit: sampling and delay, motor lag, per-actuator gains.

All are small-perturbation statements about the orbit of
:func:`tiltalloc.analysis.floquet.floquet_analysis`, made from the loop linearised along it
and split at the actuators (planar loops, rotating-frame chart of :mod:`.frames`): the plant
``y' = A_p(t) y + B_p(t) du`` with the inputs held at the orbit's, and the control law
``du = K(t) y``, each by central differences of the field at the Gauss nodes of the Magnus
steps.  Each boundary is where a multiplier of the perturbed periodic loop leaves the unit
circle; the null-space multipliers of a neutral or drifting orbit (pinv) are set aside by
matching them to the unperturbed orbit's (they are what a perturbation does not destabilise).

- **sampled loop and delay** (``controller.rate``, ``controller.delay``): zero-order hold of
  the plant over each sample (the plant's matrices at the sample's middle), the law applied
  ``k`` samples late through a chain of unit delays; the multipliers are those of the product
  of the samples' maps over one period.  The rate is rounded to a whole number of samples
  per period (the sampled loop is periodic only then), except on the circle, where the loop
  is autonomous in the rotating frame and every sample's map is the same: there the exact
  ``1/rate``, as :mod:`.sampled` does.
- **motor lag**: ``1/(tau s + 1)`` on each propeller input, the tilt unlagged.
- **gain margins**, form 1 (today's): the deviation from the orbit's input scaled by g on one
  actuator (``du_i -> g du_i``); the interval of g around 1 with the loop stable.  Form 2
  (``u_i -> g u_i``, a real actuator gain error, which moves the orbit):
  :func:`whole_input_gains` shoots the orbit again at each g, warm-started from the nearest
  stable g's orbit, with coarse tolerances (a verdict, not a multiplier): each side is
  scanned at 2 and 4 (1/2, 1/4), the first loss refined by 3 bisections in log g.

Each boundary is also simulated from the scenario's start (compiled simulator), and both
results are printed: from the paper's start the loop can diverge well inside the orbit's
boundary.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import linear_sum_assignment

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.simulator import simulate

from .floquet import _integrate, _labelled, floquet_analysis, monodromy_along
from .floquet import propagate as _propagate
from .floquet_numerics import GAUSS, expm_taylor, field_jacobian, magnus_omega
from .frames import from_world, is_relative_equilibrium, rotating_field, to_world

__all__ = ["OrbitLinearisation", "orbit_margins", "largest_stable_delay", "lowest_stable_rate",
           "motor_lag_boundary", "gain_interval", "whole_input_gain_interval",
           "floquet_with_margins", "whole_input_gains", "MARGINAL"]

MARGINAL = 1e-7      # as analysis.sampled: a rate below this per second is not growth
MARGIN_STEPS = 40    # Magnus steps of the margins' periodic systems


class OrbitLinearisation:
    """The loop along its orbit split at the actuators: ``A_p, B_p, K`` at the nodes."""

    def __init__(self, res, steps: int = MARGIN_STEPS):
        sysm = res.system
        self.res = res
        cl, fam, loop = sysm.cl, sysm.fam, sysm.loop
        self.T = T = res.period
        self.steps = steps
        self.autonomous = is_relative_equilibrium(sysm.sc.reference)
        f = sysm.frozen_field if res.frozen else sysm.field
        sol = solve_ivp(f, (0.0, T), res.orbit_start, method="DOP853", rtol=1e-11,
                        atol=1e-11 * sysm.scale, dense_output=True)
        h = T / steps
        self.times = np.array([(k + c) * h for k in range(steps) for c in GAUSS])
        m = loop.n_input
        Ap, Bp, K = [], [], []
        for t in self.times:
            x = sol.sol(t)
            y = from_world(loop, fam, x, t)
            u0 = cl.control(t, x)[0]
            one = np.ones(len(y))
            Ap.append(field_jacobian(
                lambda tt, yy, u0=u0: rotating_field(cl, fam, yy, tt, u=u0), t, y, one))
            Bp.append(field_jacobian(
                lambda tt, du, u0=u0, y=y: rotating_field(cl, fam, y, tt, u=u0 + du), t,
                np.zeros(m), np.maximum(1.0, np.abs(u0))))
            K.append(field_jacobian(
                lambda tt, yy: cl.control(tt, to_world(loop, fam, yy, tt))[0], t, y, one))
        self.A_p, self.B_p, self.K = np.array(Ap), np.array(Bp), np.array(K)
        self.n, self.m = self.A_p.shape[1], m
        self.lagged = [i for i in range(m) if i != loop.tilt_input]
        self.input_names = list(loop.input_names)
        self.base_null = res.null
        self.n_null = len(res.null)

    # --- periodic systems ------------------------------------------------------------------
    def monodromy(self, mats: np.ndarray) -> np.ndarray:
        """Sixth-order Magnus over one period of the node matrices ``mats`` (3 per step)."""
        h = self.T / self.steps
        Phi = np.eye(mats.shape[1])
        for k in range(self.steps):
            A1, A2, A3 = mats[3 * k], mats[3 * k + 1], mats[3 * k + 2]
            a1 = h * A2
            if np.max(np.abs(a1)) > 1.0:
                # stiff (a short motor lag): Magnus's series diverges there; the exponential
                # midpoint rule (second order) stays exact for the constant stiff part
                Phi = expm_taylor(a1) @ Phi
                continue
            Phi = expm_taylor(magnus_omega(h, A1, A2, A3)) @ Phi
        return Phi

    def radius(self, M: np.ndarray, per: float) -> float:
        """Largest |mu| of M leaving out the multipliers matched to the orbit's null-space
        ones; ``per`` the time M spans (for the marginal tolerance)."""
        if not np.all(np.isfinite(M)):
            return math.inf
        mu = np.linalg.eigvals(M)
        if self.n_null and np.min(np.abs(self.base_null)) > 1.0 - 1e-3:
            ref = self.base_null ** (per / self.T)
            cost = np.abs(mu[:, None] - ref[None, :])
            r, _ = linear_sum_assignment(cost)
            mu = np.delete(mu, r)
        return float(np.max(np.abs(mu))) if len(mu) else 0.0

    def stable(self, M: np.ndarray, per: float) -> bool:
        return self.radius(M, per) < math.exp(MARGINAL * per)

    def closed(self, gain: np.ndarray | None = None) -> np.ndarray:
        G = np.ones(self.m) if gain is None else gain
        return self.A_p + np.einsum("tij,j,tjk->tik", self.B_p, G, self.K)

    def lag_stable(self, tau: float) -> bool:
        n, lg = self.n, self.lagged
        k = len(lg)
        free = [i for i in range(self.m) if i not in lg]
        N = len(self.times)
        A = np.zeros((N, n + k, n + k))
        A[:, :n, :n] = self.A_p + self.B_p[:, :, free] @ self.K[:, free, :]
        A[:, :n, n:] = self.B_p[:, :, lg]
        A[:, n:, :n] = self.K[:, lg, :] / tau
        A[:, n:, n:] = -np.eye(k) / tau
        return self.stable(self.monodromy(A), self.T)

    def gain_stable(self, i: int, g: float) -> bool:
        G = np.ones(self.m)
        G[i] = g
        return self.stable(self.monodromy(self.closed(G)), self.T)

    # --- the sampled loop ------------------------------------------------------------------
    def _interp(self, arr: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Periodic linear interpolation of node matrices at times t."""
        tt = np.concatenate([self.times - self.T, self.times, self.times + self.T])
        flat = np.concatenate([arr, arr, arr]).reshape(len(tt), -1)
        out = np.array([np.interp(t, tt, flat[:, j]) for j in range(flat.shape[1])]).T
        return out.reshape((len(t),) + arr.shape[1:])

    def samples(self, rate: float) -> tuple[float, int]:
        """(sample period, samples in the product)."""
        if self.autonomous:
            return 1.0 / rate, 1
        n_s = max(1, round(rate * self.T))
        return self.T / n_s, n_s

    def sampled_stable(self, rate: float, delay: int = 0) -> bool:
        h, n_s = self.samples(rate)
        n, m = self.n, self.m
        ts = np.arange(n_s) * h
        Ap = self._interp(self.A_p, ts + 0.5 * h)
        Bp = self._interp(self.B_p, ts + 0.5 * h)
        Ks = self._interp(self.K, ts)
        N = n + delay * m
        P = np.eye(N)
        with np.errstate(all="ignore"):
            for j in range(n_s):
                E = np.zeros((n + m, n + m))
                E[:n, :n] = Ap[j] * h
                E[:n, n:] = Bp[j] * h
                Z = expm_taylor(E)
                Phi, Gam = Z[:n, :n], Z[:n, n:]
                S = np.zeros((N, N))
                if delay == 0:
                    S[:n, :n] = Phi + Gam @ Ks[j]
                else:
                    S[:n, :n] = Phi
                    S[:n, n + (delay - 1) * m:] = Gam
                    S[n:n + m, :n] = Ks[j]
                    for q in range(1, delay):
                        S[n + q * m:n + (q + 1) * m, n + (q - 1) * m:n + q * m] = np.eye(m)
                P = S @ P
        if not np.all(np.isfinite(P)):
            return False
        return self.stable(P, n_s * h)


def _first_change(stable, grid, rel: float, up: bool = True) -> float:
    """Bisection (in log) at the first grid point where ``stable`` turns false; inf when it
    never does, 0 when it is false at the start."""
    if not stable(grid[0]):
        return 0.0
    prev = grid[0]
    for v in grid[1:]:
        if not stable(v):
            a, b = float(prev), float(v)
            while abs(b / a - 1) > rel:
                mid = math.sqrt(a * b)
                if stable(mid):
                    a = mid
                else:
                    b = mid
            return a
        prev = v
    return math.inf


def largest_stable_delay(lin: OrbitLinearisation, rate: float, k_max: int = 64) -> int | None:
    """Largest delay [samples] at ``rate`` with the sampled loop stable (-1: unstable with
    none; None: stable up to ``k_max``).  Doubling, then bisection (stability assumed to be
    lost once, as a delay does)."""
    if not lin.sampled_stable(rate, 0):
        return -1
    k = 1
    while k <= k_max and lin.sampled_stable(rate, k):
        k *= 2
    if k > k_max:
        return None if lin.sampled_stable(rate, k_max) else _bisect_int(lin, rate, k // 2,
                                                                          k_max)
    return _bisect_int(lin, rate, k // 2, k)


def _bisect_int(lin, rate, good: int, bad: int) -> int:
    while bad - good > 1:
        mid = (good + bad) // 2
        if lin.sampled_stable(rate, mid):
            good = mid
        else:
            bad = mid
    return good


def lowest_stable_rate(lin: OrbitLinearisation, rel: float = 1e-3) -> float:
    """Lowest rate [Hz] (no delay) with the sampled loop stable, as :mod:`.sampled` scans
    it (off the circle up to 500 Hz: a product of rate x period samples per evaluation)."""
    grid = np.geomspace(0.01, 1e4 if lin.autonomous else 500.0, 40)
    ok = np.array([lin.sampled_stable(f) for f in grid])
    if not ok[-1]:
        return math.inf
    bad = np.nonzero(~ok)[0]
    if len(bad) == 0:
        return float(grid[0])
    a, b = float(grid[bad[-1]]), float(grid[bad[-1] + 1])
    while b / a > 1 + rel:
        mid = math.sqrt(a * b)
        if lin.sampled_stable(mid):
            b = mid
        else:
            a = mid
    return b


def motor_lag_boundary(lin: OrbitLinearisation, rel: float = 1e-4) -> float:
    return _first_change(lin.lag_stable, np.geomspace(1e-4, 10.0, 60), rel)


def gain_interval(lin: OrbitLinearisation, i: int, rel: float = 1e-4) -> tuple[float, float]:
    """(lower, upper) gain on the deviation of input i with the loop stable around g = 1."""
    if not lin.gain_stable(i, 1.0):
        return (math.nan, math.nan)
    up = _first_change(lambda g: lin.gain_stable(i, g), np.geomspace(1.0, 1e3, 25), rel)
    lo = _first_change(lambda g: lin.gain_stable(i, 1.0 / g), np.geomspace(1.0, 1e3, 25), rel)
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
    # an evaluation budget per period ends that run as a loss instead
    calls = [0]

    def budget(f):
        def counted(t, x):
            calls[0] += 1
            if calls[0] > WHOLE_EVALS:
                raise _Lost(f"no periodic orbit (the integration stalled: over {WHOLE_EVALS} "
                            "field evaluations in one period)")
            return f(t, x)
        return counted

    system.field, system.frozen_field = budget(system.field), budget(system.frozen_field)

    def propagate(*a, **k):
        calls[0] = 0
        return _propagate(*a, **k)

    try:
        with np.errstate(all="ignore"):
            x, res, prev, rising = x0.copy(), math.inf, math.inf, 0
            for _ in range(40):  # contracts at the tracking multipliers' rate
                xT, _ = propagate(system, x, 0.0, T, frozen=True, rtol=WHOLE_RTOL)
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
                    xT, _ = propagate(system, x, 0.0, T, rtol=WHOLE_RTOL)
                    r = system.residual(xT, x)
                    res = system.norm(r)
                    if not math.isfinite(res) or res > 1e3:
                        raise _Lost(f"Newton on the period map diverged ({res:.3g})")
                    if res < WHOLE_TOL:
                        break
                    x = system.wrap(system.retract(x, -np.linalg.lstsq(A, r, rcond=None)[0]))
            if res > 1e-4:
                raise _Lost(f"no periodic orbit (shooting residual {res:.3g})")
            calls[0] = 0
            sol = _integrate(system, x, 0.0, T, not isolated, WHOLE_RTOL, True)
            M = monodromy_along(system, sol, 0.0, T, WHOLE_STEPS)
            if not np.all(np.isfinite(M)):
                raise _Lost("the linearisation along the orbit overflowed")
            mu, lab, _, Mt2, _ = _labelled(system, M, x)
    except (ConfigError, np.linalg.LinAlgError) as exc:
        raise _Lost(f"no periodic orbit ({exc})") from None
    finally:
        system.gain, system.var_order = None, 4
        del system.field, system.frozen_field  # the class's own again
    tr = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb == "tracking"]
    nul = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb != "tracking"]
    # an isolated orbit's null space counts too: it must keep contracting
    top = max(tr + (nul if isolated else []))
    return x, Mt2, float(top)


def whole_input_gains(res, i: int, g_max: float | None = None, scan: int = 2,
                      halvings: int = 3
                      ) -> dict[str, Any]:
    """The whole-input gain margin of actuator ``i`` on the orbit of ``res`` (a planar
    :class:`~.floquet.FloquetResult`): ``u_i -> g u_i`` between the allocator and the plant,
    which moves the orbit, so it is shot again at each g, warm-started from the nearest
    stable g's orbit (a few periods each; coarse tolerances, WHOLE_*).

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
    m = system.loop.n_input
    isolated = not res.frozen
    base = (res.orbit_start, res.monodromy)
    out: dict[str, Any] = {"input": system.loop.input_names[i], "shootings": 0}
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


def _simulate_from_start(sc, sets: dict[str, Any], duration: float) -> dict[str, Any]:
    try:
        r = simulate(sc.with_overrides({**sets, "sim.duration": duration}))
        s = r.summary()
        return {"set": sets, "status": str(s.get("status")),
                "final_error": s.get("final_error")}
    except Exception as exc:  # noqa: BLE001 - a failed check is reported, not fatal
        return {"set": sets, "error": str(exc)}


def orbit_margins(res, simulate_checks: bool = True, whole_input: bool = True
                  ) -> dict[str, Any]:
    """The margins on the orbit of a :class:`~.floquet.FloquetResult` (module docstring)."""
    if res.system is None or not hasattr(res.system, "cl"):
        return {"lines": ["margins                    planar loops only so far: the delay / "
                          "rate, motor-lag and both gain margins are not computed for the "
                          "3-D loop (its plant/control split is not exposed to Python)"],
                "note": "planar loops only so far: not computed for the 3-D loop"}
    sysm = res.system
    orig = sysm.original
    lin = OrbitLinearisation(res)
    rate = float(orig.get("controller.rate")) or 100.0
    rate_src = "controller.rate" if orig.get("controller.rate") else "default 100 Hz"
    k = largest_stable_delay(lin, rate)
    h, n_s = lin.samples(rate)
    f_lo = lowest_stable_rate(lin)
    tau = motor_lag_boundary(lin)
    gains = [dict(zip(("lower", "upper"), gain_interval(lin, i), strict=True),
                  input=lin.input_names[i]) for i in range(lin.m)]
    whole = [whole_input_gains(res, i) for i in range(lin.m)] if whole_input else None
    out: dict[str, Any] = {
        "rate_Hz": rate, "rate_source": rate_src, "sample_period_s": h,
        "samples_per_period": n_s if not lin.autonomous else None,
        "largest_stable_delay_samples": k,
        "largest_stable_delay_s": None if k is None or k < 0 else k * h,
        "scenario_delay_samples": int(orig.get("controller.delay")),
        "lowest_stable_rate_Hz": f_lo,
        "motor_lag_boundary_s": tau, "lagged_inputs": [lin.input_names[i] for i in lin.lagged],
        "scenario_motor_time_constant_s": float(orig.get("motor.time_constant")),
        "gain_margins_deviation": gains,
        "gain_margins_whole_input": whole,
        "how": "the loop linearised along the orbit (rotating-frame chart), split at the "
               "actuators; multipliers of the sampled (ZOH, z^-k delay chain), lagged or "
               "gain-scaled periodic loop; the orbit's neutral null-space multipliers left "
               "out",
        "scope": {
            "delay_and_rate": "on the orbit, a small-perturbation statement",
            "motor_lag": "on the orbit, a small-perturbation statement",
            "gain_deviation": "u = u_orbit + g (u - u_orbit) on one actuator, on the orbit",
            "gain_whole_input": "u -> g u on one actuator (moves the orbit: shot again at "
                                "each g, warm-started from the nearest stable g's orbit), "
                                f"scanned to {WHOLE_G_MAX:g} and 1/{WHOLE_G_MAX:g}, edges to "
                                "a factor of about 1.1"}}
    sim: dict[str, Any] = {}
    if simulate_checks:
        base = {"sim.dt": min(0.001, 0.1 / rate)}
        if k is not None and k >= 0:
            sim["delay"] = [_simulate_from_start(orig, {**base, "controller.rate": rate,
                                                        "controller.delay": kk}, 60.0)
                            for kk in (k, k + 1)]
        if math.isfinite(tau) and tau > 0:
            sim["motor_lag"] = [_simulate_from_start(orig, {"motor.time_constant": tt},
                                                     60.0) for tt in (0.9 * tau, 1.1 * tau)]
    out["simulated_from_start"] = sim
    ktxt = ("unstable without delay" if k == -1 else "beyond 64" if k is None
            else f"{k} samples ({1000 * k * h:.1f} ms)")
    lines = [f"margins (on the orbit)     largest stable delay at {rate:g} Hz ({rate_src}): "
             f"{ktxt}; lowest stable rate, no delay: {f_lo:.4g} Hz",
             f"                           motor lag (on the orbit): stable for tau < "
             f"{tau:.4g} s (lag on {', '.join(out['lagged_inputs'])})"]
    for g in gains:
        lines.append(f"                           gain on the deviation (du -> g du, u* kept; "
                     f"on the orbit) at {g['input']}: {g['lower']:.4g} .. {g['upper']:.4g}")
    for w in whole or []:
        lines.append(f"                           gain on the whole input (u -> g u, orbit "
                     f"shot at each g) at {w['input']}: {_edge(w, 'lower')} .. "
                     f"{_edge(w, 'upper')}")
    if whole is None:
        lines.append("                           gain on the whole input (u -> g u): not run "
                     "(analyze --no-gain-scan)")
    for kind, runs in sim.items():
        txt = "; ".join(f"{', '.join(f'{a}={b:g}' for a, b in r['set'].items() if a != 'sim.dt')}"
                        f": {r.get('status', r.get('error'))}" for r in runs)
        lines.append(f"simulated from the start   {kind}: {txt}")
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
    planar loops)."""
    return whole_input_gains(floquet_analysis(scenario, allocator), i, g_max=g_max,
                             halvings=halvings)
