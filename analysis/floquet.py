"""Floquet stability of the closed loop on any periodic reference, planar and 3-D.

The loop on a periodic path has a periodic orbit (or, where the allocator's null-space
coordinates drift, a periodic orbit of the loop with those coordinates frozen).  This module
finds it by shooting and linearises the loop along it:

1. **The orbit.**  The run from the scenario's start (:mod:`scipy.integrate.solve_ivp`,
   DOP853) over a whole number of periods long enough for the designed tracking transient
   to die, then the fixed point of the *frozen* loop's period map: its inputs lose the
   null-space component that moves the null-space coordinates (their tracking is unchanged:
   that component is in the null space of the effectiveness), so they keep the values the
   run reached, and the map contracts at the tracking multipliers' rate.  Where the true
   loop's null-space multipliers are then inside the unit circle, Newton on the true period
   map (the step by least squares on ``M - I``) moves to the loop's own isolated orbit;
   else the orbit stays frozen, and the true loop's drift over one period is reported.
2. **The monodromy matrix** ``M = dx(T)/dx(0)`` from the variational equations
   ``Phi' = Df(t, x(t)) Phi`` along the orbit, by the sixth-order Magnus method on the
   orbit's dense output.  ``Df`` is the Jacobian of the closed-loop *field* by central
   differences (the field is compiled float64 code, which a complex step cannot pass
   through); no run is differenced.  A frozen orbit is linearised with the true loop's
   field: the planar loops along the frozen orbit in the rotating frame (on the circle that
   is today's rotating-frame Jacobian), the 3-D loop along the true run from the orbit's
   start (a trajectory, so its tracking block stays the designed one).
3. **The multipliers**, the eigenvalues of ``M`` on the state's tangent space (3-D: the
   attitude by a 3-vector, not the quaternion's 4 numbers), each labelled ``tracking`` or
   ``null space``: in the chart (tracking errors, null-space coordinates) the tracking block
   does not depend on the null-space coordinates (the allocator solves ``B u = nu``), so
   ``M`` is block triangular there and each multiplier is matched to its block's.

The systems (planar, 3-D) are in :mod:`tiltalloc.analysis.floquet_systems`; the margins on
the orbit in :mod:`tiltalloc.analysis.floquet_margins`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import linear_sum_assignment

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.io import json_safe

from .floquet_numerics import MAGNUS_STEPS, expm_taylor, field_jacobian, magnus

__all__ = ["FloquetResult", "floquet_analysis", "propagate", "field_jacobian", "shoot",
           "label_multipliers", "magnus", "expm_taylor", "RTOL", "FIELD_EVALS", "StiffLoop"]

RTOL = 1e-11          # solve_ivp's relative tolerance on the orbit and its variations
FIELD_EVALS = 200_000  # field evaluations a period before the loop counts as too stiff
NEUTRAL = 1e-6        # |mu| within this of 1: a neutral multiplier (pinv's null space)


def propagate(system, x0: np.ndarray, t0: float, t1: float, *, frozen: bool = False,
              variational: bool = False, rtol: float = RTOL, steps: int | None = None
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """The state at ``t1`` from ``x0`` at ``t0`` (and with ``variational`` the transition
    matrix ``dx(t1)/dx(t0)`` of the *true* loop's field, in the full state).

    ``frozen`` integrates the frozen loop (null-space coordinates held) for the orbit; its
    variations are still those of the true loop, linearised along that orbit.

    The variational equations ``Phi' = A(t) Phi`` are solved by the sixth-order Magnus
    method on ``steps`` equal steps (three Gauss points each, ``A`` the field's Jacobian on
    the orbit's dense output): an adaptive integrator would chase the differencing's
    rounding in its error estimate and take thousands of steps.
    """
    sol = _integrate(system, x0, t0, t1, frozen, rtol, variational)
    xT = sol.y[:, -1].copy()
    if not variational:
        return xT, None
    return xT, monodromy_along(system, sol, t0, t1, steps)


class StiffLoop(ArithmeticError):
    """The loop is too stiff for the orbit's explicit integration: a numerical limit of
    the analysis (analyze prints it as the section's line), not a verdict on the loop."""


def _integrate(system, x0, t0, t1, frozen, rtol, dense):
    f = system.frozen_field if frozen else system.field
    # the orbits here take 1300-3300 field evaluations a period (tilt-rotor, wobble, hexa);
    # a stiff loop would hold DOP853 on ever smaller steps for an hour (omni-hex + pinv):
    # stopped at FIELD_EVALS a period instead, saying so (a system's own ``field_evals``
    # first: the whole-input scan's moved orbits take a tighter one)
    per = getattr(system, "field_evals", FIELD_EVALS)
    budget = per * max(1.0, abs(t1 - t0) / system.period)
    calls = [0]

    def counted(t, x):
        calls[0] += 1
        if calls[0] > budget:
            raise StiffLoop(
                f"the Floquet analysis of {system.name}: the loop is too stiff for the orbit's "
                f"integration (DOP853 over {per} field evaluations a period, at t = "
                f"{t:.4g} s of {t0:.4g}..{t1:.4g} s; the tilt-rotor's orbit takes about 1500); "
                "not analysed")
        return f(t, x)

    sol = solve_ivp(counted, (t0, t1), x0, method="DOP853", rtol=rtol,
                    atol=rtol * system.scale, dense_output=dense)
    _check(sol, system)
    return sol


def monodromy_along(system, sol, t0: float, t1: float, steps: int | None = None
                    ) -> np.ndarray:
    """The true loop's transition matrix along the orbit ``sol`` (a dense solve_ivp
    solution) from t0 to t1 (:func:`propagate`)."""
    n = len(sol.y)
    sc = system.scale
    N = steps or getattr(system, "magnus_steps", MAGNUS_STEPS)
    jac = getattr(system, "variational_jacobian", None)
    if jac is None:
        order = getattr(system, "fd_order", 2)
        return magnus(lambda t: field_jacobian(system.field, t, sol.sol(t), sc, order),
                      t0, t1, N, n, sc)
    # the system's own chart (planar: the rotating frame), its transition matrix there
    return magnus(lambda t: jac(t, sol.sol(t)), t0, t1, N, n)


def _check(sol, system) -> None:
    if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
        raise ConfigError(f"the Floquet analysis of {system.name}: the loop's tracking error "
                          f"diverges (the integration stopped at t = {sol.t[-1]:.4g} s: "
                          f"{sol.message}); accepted: a loop that tracks its reference")


@dataclass
class FloquetResult:
    """The periodic orbit, its monodromy matrix and multipliers (module docstring).

    Attributes
    ----------
    period : float
        The orbit's period [s].
    multipliers : ndarray (complex)
        Eigenvalues of the monodromy matrix on the state's tangent space.
    labels : list of str
        ``"tracking"`` or ``"null space"`` for each multiplier.
    frozen : bool
        Whether the orbit is that of the loop with its null-space coordinates frozen.
    drift : dict
        Each null-space coordinate's change over one period of the true loop from the
        orbit's start, and whether that is a drift.
    monodromy : ndarray
        The monodromy matrix in the tangent chart.
    """

    scenario: str
    loop: str
    allocator: str
    period: float
    multipliers: np.ndarray
    labels: list[str]
    frozen: bool
    drifts: bool
    drift: dict[str, Any]
    orbit_start: np.ndarray = field(repr=False)
    monodromy: np.ndarray = field(repr=False)
    chart_monodromy: np.ndarray = field(repr=False)
    coupling: float = 0.0
    shooting_residual: float = 0.0
    transient_periods: int = 0
    null_names: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    margins: dict[str, Any] = field(default_factory=dict)
    system: Any = field(default=None, repr=False)

    @property
    def tracking(self) -> np.ndarray:
        return self.multipliers[[lb == "tracking" for lb in self.labels]]

    @property
    def null(self) -> np.ndarray:
        return self.multipliers[[lb == "null space" for lb in self.labels]]

    @property
    def stable(self) -> bool:
        """Every multiplier strictly inside the unit circle (asymptotic stability)."""
        return bool(np.all(np.abs(self.multipliers) < 1.0 - NEUTRAL))

    def verdict(self) -> str:
        """One line: the tracking error's stability and what the null space does."""
        tr = float(np.max(np.abs(self.tracking))) if len(self.tracking) else 0.0
        nl = np.abs(self.null)
        if tr >= 1.0:
            return "unstable: a tracking multiplier outside the unit circle"
        if len(nl) == 0:
            return "asymptotically stable (no null space)"
        if np.all(nl < 1.0 - NEUTRAL):
            return ("asymptotically stable: the null space contracts too"
                    + (", slowly, while its coordinates drift on the frozen orbit"
                       if self.drifts else ""))
        if np.any(nl > 1.0 + NEUTRAL):
            return (f"tracking stable; the null space is unstable (|mu| = {np.max(nl):.7g}: "
                    "its coordinates grow)")
        return ("tracking stable; the null space is neutral"
                + (" and its coordinates drift" if self.drifts else
                   " (a family of periodic orbits, no drift)"))

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "period": self.period,
            "multipliers": [{"re": float(z.real), "im": float(z.imag), "label": lb,
                             "abs": float(abs(z))}
                            for z, lb in zip(self.multipliers, self.labels, strict=True)],
            "verdict": self.verdict(), "frozen": self.frozen, "drifts": self.drifts,
            "drift": self.drift, "null_coordinates": self.null_names,
            "orbit_start": list(map(float, self.orbit_start)),
            "shooting_residual": self.shooting_residual,
            "transient_periods": self.transient_periods,
            "tracking_null_coupling": self.coupling,
            "margins": self.margins, "notes": self.notes,
            # stable or not at the scenario's own rate, delay and motor lag (on the orbit)
            "scenario_verdict": self.margins.get("verdict"),
            "how": "orbit by shooting (solve_ivp DOP853, rtol 1e-11) from the run from the "
                   "scenario's start; monodromy from the variational equations along it "
                   "(the field's Jacobian by central differences); multipliers on the "
                   "tangent space, labelled from the block-triangular (tracking, null "
                   "space) chart"})


def label_multipliers(Mc: np.ndarray, n_null: int) -> tuple[np.ndarray, list[str], float]:
    """Eigenvalues of the chart monodromy ``Mc`` (tracking coordinates first, the
    ``n_null`` null-space ones last), each labelled by the diagonal block it belongs to.

    Returns the multipliers, the labels and the coupling ``|Mc[:ne, ne:]| / |Mc|`` (zero
    when the tracking errors do not feel the null-space coordinates)."""
    mu = np.linalg.eigvals(Mc)
    ne = len(Mc) - n_null
    if n_null == 0:
        return mu, ["tracking"] * len(mu), 0.0
    blocks = np.concatenate([np.linalg.eigvals(Mc[:ne, :ne]), np.linalg.eigvals(Mc[ne:, ne:])])
    cost = np.abs(mu[:, None] - blocks[None, :])
    r, c = linear_sum_assignment(cost)
    labels = [""] * len(mu)
    for i, j in zip(r, c, strict=True):
        labels[i] = "tracking" if j < ne else "null space"
    coupling = float(np.linalg.norm(Mc[:ne, ne:]) / max(np.linalg.norm(Mc), 1e-300))
    return mu, labels, coupling


def shoot(system, *, max_iter: int = 40, tol: float = 1e-10) -> FloquetResult:
    """The orbit, the monodromy matrix and the labelled multipliers of ``system``
    (:func:`_shoot`); a loop that overflows on the way is one ConfigError, not warnings."""
    with np.errstate(all="ignore"):
        try:
            return _shoot(system, max_iter=max_iter, tol=tol)
        except np.linalg.LinAlgError as exc:
            raise ConfigError(f"the Floquet analysis of {system.name}: the tracking error "
                              f"diverges (the linearisation became singular: {exc}); "
                              "accepted: a loop that tracks its reference") from None


def _shoot(system, *, max_iter: int = 40, tol: float = 1e-10) -> FloquetResult:
    """The orbit, the monodromy matrix and the labelled multipliers of ``system``.

    The run from the start settles the tracking error; the frozen loop's period map (which
    contracts at the tracking multipliers' rate) then gives the orbit with the null-space
    coordinates where the run left them.  Where the true loop's null-space multipliers are
    inside the unit circle, Newton on the true period map moves that orbit to the loop's own
    isolated periodic orbit.
    """
    T = system.period
    n_tr = system.transient_periods()
    x, _ = propagate(system, system.start(), 0.0, n_tr * T, rtol=1e-8)
    x_run = system.wrap(x)
    x = system.freeze_start(x_run)
    res, rising = math.inf, 0
    for _ in range(max_iter):
        sol = _integrate(system, x, 0.0, T, True, RTOL, True)
        xT = sol.y[:, -1].copy()
        r = system.residual(xT, x)
        prev, res = res, system.norm(r)
        if res < tol or rising >= 2:  # converged (x is on the orbit), or not contracting
            break
        x = system.wrap(system.retract(x, r))
        rising = rising + 1 if res > 0.5 * prev else 0
    # linearised along the frozen orbit (on the circle: the family's point, where today's
    # rotating-frame Jacobian is taken), the last period integrated
    if not np.all(np.isfinite(x)):
        raise ConfigError(f"the Floquet analysis of {system.name}: the tracking error diverges "
                          "(the state became non-finite while shooting); accepted: a loop "
                          "that tracks its reference")
    if getattr(system, "linearise_on_true_run", False):
        # linearised along the true loop's run from the frozen orbit's start: a trajectory,
        # so the tracking block is exactly the designed dynamics (along the frozen orbit a
        # drift as fast as the 3-D wobble's would leak into it); the run's drift over the
        # period is tiny beside the state (3-D: alternating thrust 1e-4 of hover)
        _, M = propagate(system, x, 0.0, T, variational=True)
    else:
        M = monodromy_along(system, sol, 0.0, T)
    mu, lab, coupling, Mt, Mc = _labelled(system, M, x)
    tr = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb == "tracking"]
    if tr and max(tr) >= 1.0 - NEUTRAL:
        raise ConfigError(f"the Floquet analysis of {system.name}: the tracking error diverges "
                          f"(largest tracking multiplier |mu| = {max(tr):.4g} >= 1 along the "
                          "loop's path); accepted: a loop that tracks its reference")
    if not res < 1e3 * tol:
        raise ConfigError(f"the Floquet analysis of {system.name}: shooting for the periodic "
                          f"orbit did not converge (residual {res:.3g} after {max_iter} "
                          "iterations): the tracking error does not settle onto a periodic "
                          "orbit; accepted: a loop that tracks its periodic reference")
    nul = [abs(z) for z, lb in zip(mu, lab, strict=True) if lb == "null space"]
    frozen = bool(nul) and max(nul) >= 1.0 - 1e-3
    if nul and not frozen:
        # Newton on the true period map (the orbit is isolated), with the frozen orbit's
        # monodromy as the Jacobian: close to the true one, so convergence is fast; the
        # multipliers are then taken along the true orbit
        A = Mt - np.eye(len(Mt))
        for _ in range(20):
            xT, _ = propagate(system, x, 0.0, T)
            r = system.residual(xT, x)
            res = system.norm(r)
            if res < tol:
                break
            x = system.wrap(system.retract(x, -np.linalg.lstsq(A, r, rcond=None)[0]))
        xT, M = propagate(system, x, 0.0, T, variational=True)
        mu, lab, coupling, Mt, Mc = _labelled(system, M, x)
        if not res < 1e3 * tol:
            raise ConfigError(f"the Floquet analysis of {system.name}: Newton on the period map "
                              f"did not converge (residual {res:.3g}); accepted: a loop that "
                              "settles onto a periodic orbit")
    order = np.lexsort((np.round(mu.imag, 12), -np.abs(mu)))
    mu = mu[order]
    lab = [lab[i] for i in order]
    c0 = system.null_coordinates(x)
    # the drift of the run itself: one period of the true loop from where its transient
    # ended (FL4's psi' is not frozen there: pinv keeps it, so psi drifts at that rate)
    # (an isolated orbit: from the orbit itself, where the run is headed)
    start = x_run if frozen else x
    xr, _ = propagate(system, start, 0.0, T)
    cr = system.null_coordinates(start)
    dr = system.null_coordinates(system.fold(xr)) - cr
    drifts = bool(np.any(np.abs(dr) > system.drift_tol))
    drift = {"names": system.null_names, "at_orbit_start": c0.tolist(),
             "per_period": dr.tolist(), "units": system.null_units,
             "threshold": np.broadcast_to(system.drift_tol, dr.shape).tolist(),
             "how": "the true loop's change over one period from where the run from the "
                    "scenario's start ended its transient (frozen orbits) or from the "
                    "isolated orbit"}
    notes = list(system.notes)
    if frozen:
        notes.append("the null-space coordinates are neutral or slow here: the orbit is the "
                     "loop's with them frozen at the values the run from the start reached "
                     f"after {n_tr} periods" + ("; they drift (see drift.per_period)"
                                               if drifts else "; they do not drift"))
    return FloquetResult(system.scenario_name, system.loop_name, system.allocator_name, T, mu,
                         lab, frozen, drifts, drift, x, Mt, Mc, coupling, float(res), n_tr,
                         system.null_names, notes, system=system)


def _labelled(system, M: np.ndarray, x0: np.ndarray):
    """Multipliers, labels, coupling, the tangent and the chart monodromy."""
    C = system.chart(x0)
    Mt = system.to_tangent(M, x0)
    Mc = C @ Mt @ np.linalg.inv(C)
    mu, lab, coupling = label_multipliers(Mc, system.n_null)
    return mu, lab, coupling, Mt, Mc


def floquet_analysis(scenario, allocator: str | None = None) -> FloquetResult:
    """The Floquet analysis of one scenario (planar or 3-D) with its allocator (its
    margins: :func:`.floquet_margins.floquet_with_margins`).

    Parameters
    ----------
    scenario : str or Scenario
        A built-in name, a TOML path or a loaded scenario; its reference must be periodic.
    allocator : str, optional
        Default the scenario's.

    Returns
    -------
    FloquetResult

    Raises
    ------
    ConfigError
        A reference that is not periodic, or a loop whose tracking error diverges.
    """
    from .floquet_systems import system_for  # deferred: the 3-D kernels only when asked

    return shoot(system_for(scenario, allocator))
