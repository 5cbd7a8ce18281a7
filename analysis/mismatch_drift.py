"""State drift under plant mismatch: the split's slow flow when the plant is not the model.

The controller allocates with its model (``[vehicle]``), the plant integrates the true
parameters (``plant.*``).  In the frame rotating with the orbit the loop is ``y' = F(y)``;
its fast error coordinates sit on a slow manifold ``xi = h(psi)`` over the split, solved
from the invariance equation (:class:`_SlowManifold`), and the recorded split moves along
it.  :func:`mismatch_drift` gives that rate against the matched loop's and the loop's
equilibria inside the family; :class:`MismatchFlow` is the same flow tabulated for
:func:`tiltalloc.analysis.drift.drift_analysis` to integrate.  The derivation (scalar and
asymmetric mismatch, a different inertia ratio) is in ``docs/theory/mismatch-drift.md``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import chebyshev as C

from tiltalloc.alloc.errors import ConfigError, SimulationError
from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.plotting import finish_layout
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.alloc.status import Status

from .frames import (
    Family,
    central_jacobian,
    n_coordinates,
    require_relative_equilibria,
    rotating_field,
    to_world,
)

__all__ = ["MismatchDrift", "mismatch_drift", "plant_mismatch", "matched_scenario",
           "PLANT_KEYS", "MismatchFlow", "MismatchFamily"]

#: the plant-side keys that make the plant differ from the controller's model (realism issue)
PLANT_KEYS = ("plant.mass", "plant.k_f", "plant.inertia_top", "plant.inertia_bottom",
              "plant.theta")


def plant_mismatch(scenario: Scenario) -> dict[str, Any]:
    """The ``plant.*`` keys the scenario sets (``None`` ones mean the controller's model)."""
    return {k: scenario.get(k) for k in PLANT_KEYS if scenario.get(k) is not None}


def matched_scenario(scenario: Scenario) -> Scenario:
    """The same scenario with the plant equal to the controller's model."""
    data = copy.deepcopy(scenario.data)
    for k in PLANT_KEYS:
        data["plant"][k.partition(".")[2]] = None
    return Scenario(data, list(scenario.overrides))


def _newton(fun, z0: np.ndarray, tol: float = 1e-12, max_iter: int = 30,
            jac: list | None = None) -> tuple[np.ndarray, bool]:
    """Newton's method with a central-difference Jacobian; (z, converged).

    With ``jac`` (a list, empty or holding the Jacobian of a neighbouring solve) it is a
    chord method for warm-started solves along a manifold: the Jacobian is kept while the
    residual at least halves each step (a chord step costs one evaluation of ``fun``, a
    fresh Jacobian 2n of them) and carried to the next solve.  Without it every step has a
    fresh Jacobian: the equilibrium search keeps Newton's own basins.
    """
    z = np.array(z0, dtype=float)
    J = jac[0] if jac else None
    prev = math.inf
    if jac is not None:
        max_iter *= 2  # chord steps are cheap, and may take a few more
    for _ in range(max_iter):
        r = fun(z)
        if not np.all(np.isfinite(r)):
            return z, False
        nr = float(np.linalg.norm(r))
        if J is None or jac is None or nr > 0.5 * prev:
            J = central_jacobian(fun, z)
        prev = nr
        try:
            dz = np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            return z, False
        z = z - dz
        if jac is not None:
            jac[:] = [J]
        if np.linalg.norm(dz) <= tol * max(1.0, np.linalg.norm(z)):
            return z, bool(np.all(np.isfinite(fun(z))))
    return z, False


class _SlowManifold:
    """The loop in the rotating frame, ``y' = F(y)`` with ``y = (xi, psi[, psi'])``: the
    fast error coordinates ``xi`` solved onto the split's slow manifold
    (docs/theory/mismatch-drift.md)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.cl, self.fam = ClosedLoop(sc), Family.of(sc)
        self.loop = self.cl.loop
        self.n = 2 * self.loop.order
        self.k = self.loop.split_order
        self._warm: np.ndarray | None = None
        self._jac: list = []  # the fast coordinates' Jacobian, carried between points
        self._lag = 0.0
        self.first_order_only = False

    def field(self, y: np.ndarray) -> np.ndarray:
        return rotating_field(self.cl, self.fam, y, 0.0)

    def _base(self, psi: float) -> np.ndarray:
        # the family point of split psi is y = (0, psi): exact tracking, no split rate
        y = np.zeros(n_coordinates(self.loop))
        y[self.n] = float(psi)
        return y

    def point(self, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """``y = (h(psi), psi[, 0])`` with ``F_xi = 0`` (first order) and ``F`` there."""
        y = self._base(psi)
        n = self.n

        def fast(z):
            yy = y.copy()
            yy[:n] = z
            return self.field(yy)[:n]

        z0 = self._warm if self._warm is not None else y[:n]
        z, ok = _newton(fast, z0, jac=self._jac)
        if not ok:
            z, ok = _newton(fast, y[:n])
        if not ok:
            raise SimulationError(f"the fast error coordinates have no quasi-steady state at "
                                  f"psi = {psi:.4g} rad (Newton did not converge)", None)
        self._warm = z
        y[:n] = z
        return y, self.field(y)

    def _solve(self, psi: float, slope: np.ndarray | None, z0: np.ndarray) -> np.ndarray:
        """The fast coordinates at ``psi`` with ``F_xi = slope * F_psi`` (the invariance
        equation with ``h'(psi) = slope``; ``None``: ``F_xi = 0``, first order)."""
        y = self._base(psi)
        n = self.n

        def res(z):
            yy = y.copy()
            yy[:n] = z
            F = self.field(yy)
            return F[:n] if slope is None else F[:n] - slope * F[n]

        z, ok = _newton(res, z0)
        if not ok:
            raise SimulationError(f"the invariance equation has no solution at psi = "
                                  f"{psi:.4g} rad (Newton did not converge)", None)
        y[:n] = z
        return y

    def invariant_point(self, psi: float, width: float = 0.05, nodes: int = 7,
                        max_iter: int = 40) -> np.ndarray:
        """The point of the (exactly) invariant slow manifold at ``psi``.

        Solves ``F_xi(h(psi), psi) = h'(psi) F_psi(h(psi), psi)`` by collocation: ``h`` a
        Chebyshev polynomial on ``[psi - width, psi + width]``, fixed-point iteration from
        the first-order ``F_xi = 0`` (each sweep contracts by about ``|h'| |dF_psi/dxi| /
        |lambda_fast|``, ~0.1 here).  First-order family only (FL3); for FL4 the first-order
        point is returned.
        """
        if self.k != 1:
            return self.point(psi)[0]
        warm = self._warm
        while True:  # near the family's edge the manifold ends: a narrower stencil
            try:
                return self._invariant_point(psi, width, nodes, max_iter)
            except SimulationError:
                if width < 1e-4:
                    raise
                width *= 0.25
                self._warm = warm

    def _invariant_point(self, psi: float, width: float, nodes: int, max_iter: int
                         ) -> np.ndarray:
        n = self.n
        x = psi + width * np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)
        Z = np.array([self.point(float(p))[0][:n] for p in x])
        u = (x - psi) / width

        def deriv(Z, at):
            return C.chebval(at, C.chebder(C.chebfit(u, Z, nodes - 1))).T / width

        for _ in range(max_iter):
            D = deriv(Z, u)
            Z1 = np.array([self._solve(float(p), D[i], Z[i])[:n] for i, p in enumerate(x)])
            change = float(np.max(np.abs(Z1 - Z)))
            Z = Z1
            if change < 1e-12 * max(1.0, float(np.max(np.abs(Z)))):
                break
        z0 = C.chebval(0.0, C.chebfit(u, Z, nodes - 1))
        return self._solve(psi, deriv(Z, np.array([0.0]))[0], z0)

    def split_rate(self, y: np.ndarray) -> float:
        """The recorded split's rate at ``y``: its derivative along the field."""
        F = self.field(y)
        eps = 1e-6 / max(1e-300, float(np.linalg.norm(F)))
        return (self.split(y + eps * F) - self.split(y - eps * F)) / (2 * eps)

    def rate(self, psi: float, fallback: bool = False) -> tuple[float, float, np.ndarray]:
        """Slow rate of the recorded split at ``psi``: on the first-order manifold
        (``F_xi = 0``, its split moving as ``(d split / d psi) psi'``) and on the invariant
        one (:meth:`invariant_point`); and the invariant point.  Under an asymmetric
        mismatch the orbit's lag changes with psi, so the split's rate is not psi's."""
        y0, F0 = self.point(psi)
        h = 1e-5
        warm = self._warm
        sp = self.split(self.point(psi + h)[0])
        sm = self.split(self.point(psi - h)[0])
        self._warm = warm
        first = (sp - sm) / (2 * h) * float(F0[-1])
        if self.k != 1:  # second order: delta'' at delta' = 0
            return first, first, y0
        try:
            y = self.invariant_point(psi)
        except SimulationError:
            if not fallback:
                raise
            self.first_order_only = True  # no slow manifold here: first order it is
            return first, first, y0
        return first, self.split_rate(y), y

    def split(self, y: np.ndarray) -> float:
        """The simulator's ``split`` column at ``y``: the angle of the net thrust from the
        mid line, from the propellers' speeds (the controller's theta, as recorded)."""
        x = to_world(self.loop, self.fam, y, 0.0)
        ix = self.loop.index
        q = np.array([x[ix["omega1"]] ** 2, x[ix["omega2"]] ** 2])
        return float(self.fam.delta_of_q(q[0], q[1]))

    def psi_at_split(self, delta: float) -> float:
        """The slow coordinate psi whose manifold point has the recorded split ``delta``
        (psi differs from it by the orbit's steady lag under mismatch)."""
        # psi may pass theta: the plant's thrust lags the model's mid line by the orbit's
        # steady lag, so psi = split + lag
        edge = 0.5 * math.pi * (1.0 - 1e-6)
        psi = float(delta) + self._lag  # start from the last point's lag
        for _ in range(60):
            y, _ = self.point(psi)
            err = float(delta) - self.split(y)
            if abs(err) < 1e-13:
                self._lag = psi - float(delta)
                return psi
            h = 1e-6 if psi < 0 else -1e-6  # step inwards
            yp, _ = self.point(psi + h)
            slope = (self.split(yp) - self.split(y)) / h
            step = err / (slope if abs(slope) > 1e-6 else 1.0)
            # damped: the lag can be large (a propeller far weaker than the model's)
            psi = float(np.clip(psi + float(np.clip(step, -0.05, 0.05)), -edge, edge))
        if abs(err) > 1e-9:
            raise SimulationError(f"no point of the slow manifold has the split {delta:.4g} "
                                  f"rad (closest {delta - err:.4g})", None)
        return psi

    def equilibrium(self, psi0: float) -> dict[str, Any] | None:
        """The full loop's equilibrium near the manifold point at ``psi0`` (Newton on all of
        F), with its eigenvalues; None if there is none nearby."""
        y0, _ = self.point(psi0)
        y, ok = _newton(self.field, y0)
        th = self.fam.theta
        if not ok or not abs(y[self.n]) < th + 1.0:
            return None
        try:
            s = self.split(y)
        except (ValueError, np.linalg.LinAlgError):
            return None
        if not abs(s) < th:
            return None
        eig = np.linalg.eigvals(central_jacobian(self.field, y))
        top = float(np.max(eig.real))
        return {"split": s, "psi": float(y[self.n]), "stable": bool(top < -1e-9),
                "max_real_eigenvalue": top,
                "position_error": float(np.hypot(y[0], y[1])),
                "residual": float(np.linalg.norm(self.field(y)))}


class MismatchFlow:
    """The recorded split's slow flow under mismatch, tabulated over the family (Chebyshev
    interpolants of its rate and of q1, q2 on the invariant slow manifold), in the shape
    :func:`drift_analysis` integrates (:class:`SlowFlow`'s call and ``oscillation``)."""

    def __init__(self, sc: Scenario, degree: int = 32):
        sm = _SlowManifold(sc)
        self.fam, self.order = sm.fam, 1
        self.edge = sm.fam.theta * 0.995  # the manifold point needs both speeds > 0
        x = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        rate, q1, q2, first, q1f, q2f = (np.empty(len(x)) for _ in range(6))
        # continuation from the centre out to each edge: near an edge the model's family
        # point is no start for Newton (a speed there is imaginary), the neighbour's is
        sm.psi_at_split(0.0)
        centre, lag = sm._warm, sm._lag
        up = [i for i in np.argsort(x) if x[i] >= 0]
        down = [i for i in np.argsort(-x) if x[i] < 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            for side in (up, down):
                sm._warm, sm._lag = centre, lag
                for i in side:
                    psi = sm.psi_at_split(float(self.edge * x[i]))
                    f1, f, y = sm.rate(psi, fallback=True)
                    sm._warm = y[:sm.n].copy()
                    w = self._speeds(sm, y)
                    rate[i], q1[i], q2[i] = f, w[0] ** 2, w[1] ** 2
                    first[i], q1f[i], q2f[i] = f1, *(self._speeds(sm, sm.point(psi)[0]) ** 2)
        # a split-holding allocator's split mode is as fast as the errors: no invariant slow
        # manifold, but the first-order one still passes through its equilibria exactly
        self.first_order = sm.first_order_only
        if self.first_order:  # one manifold for every node, or the table is not smooth
            rate, q1, q2 = first, q1f, q2f
        dom = [-self.edge, self.edge]
        fit = C.Chebyshev.fit
        self._rate = fit(self.edge * x, rate, degree, domain=dom)
        self._q = [fit(self.edge * x, q1, degree, domain=dom),
                   fit(self.edge * x, q2, degree, domain=dom)]

    @staticmethod
    def _speeds(sm: _SlowManifold, y: np.ndarray) -> np.ndarray:
        x = to_world(sm.loop, sm.fam, y, 0.0)
        ix = sm.loop.index
        return np.array([x[ix["omega1"]], x[ix["omega2"]]])

    def __call__(self, delta: float, ddelta: float = 0.0) -> tuple[float, int]:
        return float(self._rate(delta)), int(Status.OK)

    def oscillation(self, delta: float, t: float, ddelta: float = 0.0) -> float:
        return 0.0  # the circle: no periodic part

    def tabulate(self) -> None:
        """Already tabulated."""

    def q(self, delta, t=0.0) -> np.ndarray:
        d = np.asarray(delta, dtype=float)
        return np.array([np.maximum(self._q[0](d), 0.0), np.maximum(self._q[1](d), 0.0)])


class MismatchFamily:
    """The controller's :class:`Family` with the squared speeds of the mismatched loop's
    slow manifold (the plant flies a different level and lag than the model's family)."""

    def __init__(self, fam: Family, flow: MismatchFlow):
        self._fam, self._flow = fam, flow

    def __getattr__(self, name):
        return getattr(self._fam, name)

    def q(self, delta, t=0.0) -> np.ndarray:
        return self._flow.q(delta, t)


@dataclass
class MismatchDrift:
    """The split's slow flow when the plant differs from the controller's model.

    Attributes
    ----------
    mismatch : dict
        The ``plant.*`` keys set.
    applicable : bool
        Whether the orbit is still a relative equilibrium (mass, k_f, theta: yes; a different
        inertia ratio r: no, see ``reason``).
    delta : float
        The split (the simulator's ``split`` column) the rate is evaluated at.
    rate, rate_matched : float
        The split's slow rate ``d^k delta`` at ``delta`` under the mismatch and in the
        matched loop (rad/s; FL4: rad/s^2 at ``delta' = 0``).
    rate_ratio : float
        ``rate / rate_matched``; ``change`` says ``faster``, ``slower`` or ``unchanged``.
    rate_first_order : float
        The first-order (quasi-steady) rate; ``|rate - rate_first_order|`` estimates the
        theory's error.
    exact : bool
        True for a scalar mismatch (``plant.k_f`` equal, ``plant.theta`` unset): the
        manifold is then exactly invariant and ``rate`` exact.
    psi, position_error : float
        On the slow manifold at ``delta``: the split coordinate ``psi = beta - phi`` (which
        differs from ``delta`` by the orbit's steady lag) and the steady position error [m].
    equilibrium : dict or None
        The stable (or, failing that, any) equilibrium of the full loop inside the family:
        ``split``, ``psi``, ``stable``, ``max_real_eigenvalue``, ``position_error``.
    holds : bool
        Whether the loop holds the split: it has a stable equilibrium inside the family.
    """

    scenario: str
    loop: str
    allocator: str
    mismatch: dict[str, Any]
    applicable: bool
    reason: str
    delta: float = math.nan
    rate: float = math.nan
    rate_matched: float = math.nan
    rate_first_order: float = math.nan
    exact: bool = False
    psi: float = math.nan
    position_error: float = math.nan
    equilibrium: dict[str, Any] | None = None
    equilibria: list[dict[str, Any]] = field(default_factory=list)
    holds: bool = False
    order: int = 1
    rate_note: str = ""
    curve: dict[str, list[float]] = field(default_factory=dict, repr=False)

    @property
    def rate_ratio(self) -> float:
        if not (math.isfinite(self.rate) and self.rate_matched):
            return math.nan
        return self.rate / self.rate_matched

    @property
    def change(self) -> str:
        r = self.rate_ratio
        if not math.isfinite(r):
            return "n/a"
        if abs(r - 1.0) < 1e-6:
            return "unchanged"
        return "faster" if abs(self.rate) > abs(self.rate_matched) else "slower"

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "mismatch": self.mismatch, "applicable": self.applicable, "reason": self.reason,
            "order": self.order, "delta": self.delta, "rate": self.rate,
            "rate_matched": self.rate_matched, "rate_ratio": self.rate_ratio,
            "change": self.change, "rate_first_order": self.rate_first_order,
            "exact": self.exact, "psi": self.psi, "position_error": self.position_error,
            "equilibrium": self.equilibrium, "equilibria": self.equilibria,
            "holds": self.holds, "rate_note": self.rate_note, "curve": self.curve,
            "how": "the full loop's field F in the rotating frame (y = (xi, psi)); the "
                   "slow manifold xi = h(psi) from the invariance equation F_xi(h, psi) = "
                   "h'(psi) F_psi (Chebyshev collocation about psi, started from F_xi = 0); "
                   "the recorded split's rate is its derivative along F there; equilibria "
                   "by Newton on all of F, stability from its Jacobian's eigenvalues",
        })

    def plot(self, fig=None):
        """The split's slow rate over the family, mismatched against matched."""
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

        if fig is None:
            fig = plt.figure(figsize=(6, 4))
        ax = fig.subplots()
        c = self.curve
        if c:
            ax.plot(c["split"], c["rate"], label="mismatched plant")
            ax.plot(c["split_matched"], c["rate_matched"], "--", label="matched")
        if self.equilibrium is not None:
            ax.plot([self.equilibrium["split"]], [0.0], "ko" if self.equilibrium["stable"]
                    else "kx", label="equilibrium")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel(r"split $\delta$ [rad]")
        ax.set_ylabel(r"$\dot\delta$ [rad/s]" if self.order == 1
                      else r"$\ddot\delta$ [rad/s$^2$]")
        ax.set_title(f"{self.scenario} + {self.allocator}: "
                     + ", ".join(f"{k}={v}" for k, v in self.mismatch.items()), fontsize=9)
        ax.legend(fontsize=8)
        finish_layout(fig)
        return fig


def _scalar_mismatch(sc: Scenario) -> bool:
    p = sc.data["plant"]
    kf = p.get("k_f")
    return (p.get("theta") is None and (kf is None or kf[0] == kf[1])
            and sc.plant.r == sc.vehicle.r)


def mismatch_drift(scenario: str | Scenario, allocator: str | None = None,
                   overrides: list[str] | dict | None = None, delta: float = 0.0,
                   n_curve: int = 21, matched: bool = True) -> MismatchDrift:
    """Predict the split's drift when the plant differs from the controller's model.

    The controller allocates with its model (``[vehicle]``), the plant integrates the true
    parameters (``plant.mass``, ``plant.k_f``, ``plant.inertia_*``, ``plant.theta``).  The
    prediction comes from the full loop's field in the rotating frame (the same
    :class:`~tiltalloc.alloc.ClosedLoop` and :class:`Family` pieces as
    :func:`drift_analysis`), not from a simulation:

    - the rate of the split at ``delta`` on the slow manifold, against the matched loop's at
      the same split (for ``pinv``: does the drift speed up or slow down, and by how much);
    - the equilibria of the full loop inside the family and their stability (for
      ``nullspace``: does it still hold the split, and where).

    Parameters
    ----------
    scenario : str or Scenario
    allocator : str, optional
        Default the scenario's.
    overrides : list of str or dict, optional
        ``--set`` assignments, e.g. ``{"plant.mass": 1.1}``.
    delta : float
        The split (the ``split`` column, rad) at which to compare the rates.
    n_curve : int
        Points of the rate curve over the family (0: none).
    matched : bool
        Also derive the matched loop's rate and curve, to compare with (False: skip them,
        ``rate_matched`` is NaN; a caller that needs only the rate and the verdict).

    Returns
    -------
    MismatchDrift

    Raises
    ------
    ConfigError
        A reference other than the circle (the mismatched orbit is then no relative
        equilibrium; the periodic case is not derived).
    """
    sc = resolve_scenario(scenario, allocator, overrides)
    require_relative_equilibria(sc, "the mismatch drift prediction")
    loop = sc.loop
    mm = plant_mismatch(sc)
    base = dict(scenario=sc.name, loop=loop.name, allocator=sc.allocator_name, mismatch=mm,
                order=loop.split_order)
    if loop.split_order == 0:
        return MismatchDrift(**base, applicable=False, holds=True, reason=(
            "the tilt is prescribed: no family, nothing drifts (a mismatch only moves the "
            "steady tracking error)"))
    r, r_p = sc.vehicle.r, sc.plant.r
    if not math.isclose(r, r_p, rel_tol=1e-12):
        W = Family.of(sc).omega
        rate = (r_p - r) * W / (1.0 - r_p)
        return MismatchDrift(**base, applicable=False, holds=False, reason=(
            f"the plant's inertia ratio r = {r_p:.4g} differs from the model's {r:.4g}: the "
            "controller's mid line (1 - r) alpha turns against the plant's at "
            f"(r_p - r) alpha' = {rate:+.3g} rad/s, so no orbit is a relative equilibrium "
            "and no allocator holds the split; the loop loses tracking once that angle is "
            "large"))
    sm = _SlowManifold(sc)
    sm0 = _SlowManifold(matched_scenario(sc)) if matched else None
    th = sm.fam.theta
    if not abs(delta) < th:
        raise ConfigError(f"delta={delta:g} is outside the family |delta| < theta = {th:.4g}")
    with np.errstate(divide="ignore", invalid="ignore"):  # probes past a stopped propeller
        return _mismatch(sc, sm, sm0, base, delta, n_curve)


def _mismatch(sc, sm, sm0, base, delta, n_curve) -> MismatchDrift:
    th = sm.fam.theta
    psi = sm.psi_at_split(delta)
    if sm.k != 1:
        # FL4: the family is (delta, delta') and at delta' = 0 pinv's delta'' vanishes --
        # its drift runs on the delta' the transient leaves; a rate to compare needs the
        # two-dimensional slow flow, which is not derived here
        y = sm.point(psi)[0]
        f1 = f = f0 = math.nan
    else:
        f1, f, y, f0 = _rates(sm, sm0, psi, delta)
    return _finish(sc, sm, sm0, base, delta, n_curve, th, psi, f1, f, f0, y)


def _rates(sm, sm0, psi, delta):
    try:
        f1, f, y = sm.rate(psi)
    except (SimulationError, ValueError):
        # no slow manifold: the split mode is as fast as the errors (a split-holding
        # allocator), so there is no slow rate to give -- its equilibrium is the answer
        y = sm.point(psi)[0]
        f1, f = math.nan, math.nan
    f0 = math.nan
    if sm0 is not None:
        try:
            _, f0, _ = sm0.rate(sm0.psi_at_split(delta))
        except (SimulationError, ValueError):
            pass
    return f1, f, y, f0


def _finish(sc, sm, sm0, base, delta, n_curve, th, psi, f1, f, f0, y) -> MismatchDrift:
    # the rate curve over the family, and the equilibria where it changes sign
    grid = np.linspace(-th, th, max(n_curve, 2) + 2)[1:-1] * 0.98 if n_curve else []
    curve = {"split": [], "rate": [], "split_matched": [], "rate_matched": []}
    psis, rates = [], []
    sm._warm = None
    for p in grid:
        try:
            yy, F = sm.point(float(p))
            s = sm.split(yy)
        except (SimulationError, ValueError):
            continue
        psis.append(float(p))
        rates.append(float(F[-1]))
        curve["split"].append(s)
        curve["rate"].append(float(F[-1]))
    if sm0 is not None:
        sm0._warm = None
        for p in grid:
            try:
                yy, F = sm0.point(float(p))
            except (SimulationError, ValueError):
                continue
            curve["split_matched"].append(sm0.split(yy))
            curve["rate_matched"].append(float(F[-1]))
    starts = [psi] + [0.5 * (psis[i] + psis[i + 1]) for i in range(len(psis) - 1)
                      if rates[i] == 0.0 or rates[i] * rates[i + 1] < 0]
    eqs: list[dict[str, Any]] = []
    for p0 in starts:
        sm._warm = None
        try:
            e = sm.equilibrium(p0)
        except (SimulationError, ValueError):
            e = None
        if e is not None and not any(abs(e["psi"] - o["psi"]) < 1e-8 for o in eqs):
            eqs.append(e)
    stable = [e for e in eqs if e["stable"]]
    eq = (min(stable, key=lambda e: abs(e["split"] - delta)) if stable
          else (eqs[0] if eqs else None))
    holds = bool(stable)
    if holds:
        why = (f"holds the split: a stable equilibrium at split {eq['split']:+.4g} rad "
               f"(slowest mode {eq['max_real_eigenvalue']:+.3g})")
    elif eqs:
        why = f"does not hold the split: its equilibrium at split {eq['split']:+.4g} is unstable"
    else:
        why = "does not hold the split: no equilibrium inside the family, the split drifts"
    note = "" if sm.k == 1 else (
        "no rate: the family is (delta, delta') and at delta' = 0 the split's delta'' "
        "vanishes; the drift runs on the delta' the transient leaves, and the "
        "two-dimensional slow flow under mismatch is not derived")
    if sm.k == 1 and not math.isfinite(f):
        note = ("no slow rate: the split mode is as fast as the errors here (no slow "
                "manifold); the equilibrium is the answer")
    return MismatchDrift(**base, applicable=True, reason=why, delta=float(delta), rate=f,
                         rate_matched=f0, rate_first_order=f1, exact=_scalar_mismatch(sc),
                         psi=float(psi), position_error=float(np.hypot(y[0], y[1])),
                         equilibrium=eq, equilibria=eqs, holds=holds, rate_note=note,
                         curve=curve)
