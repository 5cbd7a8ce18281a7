"""Linearised error dynamics: the designed polynomial and the real loop linearised on the orbit.

Designed dynamics
-----------------
Under exact linearisation each axis's position error obeys the designed polynomial
``d(s) = s^n + k1 s^(n-1) + ... + kn`` (FL3: n = 3, gait: n = 2, FL4: n = 4).  Broken at the
virtual input, each axis is the loop ``L(s) = (k1 s^(n-1) + ... + kn) / s^n`` (n integrators
closed by the gains), whose margins and sensitivity peak describe the robustness of the
design; ``T = L / (1 + L)`` is the response to a reference step without feed-forward.

The real loop, linearised
-------------------------
The circular orbit is a relative equilibrium: in the frame that rotates with the reference
(``beta = Omega t``) the closed loop is autonomous.  Its coordinates here are the rotated
errors and the split: ``y = (R(-beta) e_p, R(-beta) e_v, R(-beta) e_a[, R(-beta) e_j], psi
[, psi'])`` with ``e = actual - reference`` and ``psi = beta - phi`` (on the orbit the split
angle ``delta``, see :mod:`analysis.drift`).  Acceleration, jerk and snap are computed from
the vehicle model and the plant's state derivative, not from the controller's ``B``, so a
wrong effectiveness (``controller.effectiveness = paper_eq27``) shows up instead of being
assumed away.  The Jacobian is taken by central differences of the full nonlinear loop
(``build_problem`` + allocator + ``plant``).

What it must show: where ``B`` has full rank and the allocator solves ``B u = nu`` exactly,
the error obeys the designed ODE exactly, so in these coordinates the Jacobian is block
triangular at every point of the family, equilibrium or not.  In the rotating frame the error
block is the designed one conjugated by ``R(-Omega t)``: its eigenvalues are the designed
poles shifted by ``+- i Omega`` (Omega = 1: ``-1 +- i`` instead of ``-1``).  The rest is the
internal mode along the family, the slope ``f'(delta)`` of the drift flow
``delta' = f(delta)`` (FL4: two modes, those of the flow of ``(delta, delta')``).  For
``pinv`` the orbit is not even an equilibrium -- ``f(delta) > 0`` is the drift -- and the
extra mode is the flow's slope (zero at ``delta = 0``, where ``f`` is even).  An allocator
that solves ``B u = nu`` only approximately (``qp`` and the ``gait`` schedule minimise
``||B u - nu||^2 + eps ||u - u_p||^2``) moves the designed poles: a repeated pole of
multiplicity ``k`` spreads by about ``(eps / sigma_min(B)^2)^(1/k)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from scipy.optimize import linear_sum_assignment

from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.plotting import finish_layout
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop

from .frames import (
    Family,
    central_jacobian,
    from_world,
    require_relative_equilibria,
    rotating_field,
)

__all__ = ["LinearAnalysis", "linear_analysis", "designed_polynomial", "designed_system",
           "loop_transfer", "rotating_jacobian", "sensitivity_peak", "real_loop", "RealLoop",
           "actuator_margins", "gain_interval", "gain_scan", "marginal_modes"]


def designed_polynomial(gains) -> np.ndarray:
    """Coefficients of ``d(s) = s^n + k1 s^(n-1) + ... + kn`` (highest power first)."""
    return np.concatenate([[1.0], np.asarray(gains, dtype=float)])


def designed_system(gains) -> control.StateSpace:
    """Both axes' error dynamics as one ``control.ss`` (companion form, output e_x, e_y)."""
    k = np.asarray(gains, dtype=float)
    n = len(k)
    A1 = np.zeros((n, n))
    A1[:-1, 1:] = np.eye(n - 1)
    A1[-1, :] = -k[::-1]  # e^(n) = -kn e - ... - k1 e^(n-1)
    A = np.kron(np.eye(2), A1)
    B = np.kron(np.eye(2), np.eye(n)[:, -1:])
    C = np.kron(np.eye(2), np.eye(n)[:1, :])
    return control.ss(A, B, C, np.zeros((2, 2)))


def loop_transfer(gains) -> control.TransferFunction:
    """One axis broken at the virtual input: ``L(s) = (k1 s^(n-1) + ... + kn) / s^n``."""
    k = np.asarray(gains, dtype=float)
    return control.tf(k, np.concatenate([[1.0], np.zeros(len(k))]))


def sensitivity_peak(Lsys: control.TransferFunction) -> tuple[float, float]:
    """``max |1/(1 + L(jw))|`` and its frequency (dense grid, then golden refinement)."""
    from scipy.optimize import minimize_scalar

    w = np.logspace(-3, 3, 6001)
    S = 1.0 / (1.0 + Lsys(1j * w))
    i = int(np.argmax(np.abs(S)))
    if i == len(w) - 1:  # still rising at the top of the grid: the sup is |S(inf)|
        return float(max(np.abs(S[i]), abs(_at_infinity(Lsys)))), math.inf
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
    r = minimize_scalar(lambda x: -abs(1.0 / (1.0 + Lsys(1j * x))), bounds=(lo, hi),
                        method="bounded", options={"xatol": 1e-10})
    return float(-r.fun), float(r.x)


def _at_infinity(Lsys: control.TransferFunction) -> complex:
    """S(inf) = 1 / (1 + L(inf)) of a proper L."""
    num, den = (np.atleast_1d(np.squeeze(c)) for c in (Lsys.num[0][0], Lsys.den[0][0]))
    l_inf = num[0] / den[0] if len(num) == len(den) else 0.0
    return 1.0 / (1.0 + l_inf)


def rotating_jacobian(scenario: str | Scenario, allocator: str | None = None,
                      delta: float = 0.0, t: float = 0.0,
                      rel_step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian of the full closed loop at the orbit point of split ``delta``, rotating frame.

    Returns ``(A, residual)``: the central-difference Jacobian and ``d xi/dt`` at the point
    (zero for an exact relative equilibrium; the drift for ``pinv``).
    """
    sc = resolve_scenario(scenario, allocator)
    require_relative_equilibria(sc, "the rotating-frame Jacobian")
    cl, fam = ClosedLoop(sc), Family.of(sc)
    return _jacobian(cl, fam, delta, t, rel_step)


def _jacobian(cl: ClosedLoop, fam: Family, delta: float, t: float,
              rel_step: float) -> tuple[np.ndarray, np.ndarray]:
    loop = cl.loop
    x0 = fam.state(loop, delta, t)
    xi0 = from_world(loop, fam, x0, t)
    A = central_jacobian(lambda xi: rotating_field(cl, fam, xi, t), xi0, rel_step)
    return A, rotating_field(cl, fam, xi0, t)


def _match(computed: np.ndarray, expected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Assign each expected eigenvalue its nearest computed one; return (matched, extra)."""
    cost = np.abs(expected[:, None] - computed[None, :])
    r, c = linear_sum_assignment(cost)
    matched = np.empty(len(expected), dtype=complex)
    matched[r] = computed[c]
    extra = np.delete(computed, c)
    return matched, extra


def _cplx(z) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in np.atleast_1d(z)]


@dataclass
class LinearAnalysis:
    """Designed linear error dynamics and the linearised real loop of one scenario.

    Attributes
    ----------
    designed_poles : ndarray
        Roots of the designed polynomial (one axis).
    wn, zeta : ndarray
        Natural frequency and damping of the designed system's poles, both axes
        (``control.damp``).
    step : dict
        ``control.step_info`` of ``T = L/(1 + L)``.
    margins : dict
        Gain margin (a gain *reduction* margin when < 1), phase margin [deg], crossover
        frequencies and the sensitivity peak ``Ms`` of the loop ``L``.
    eigenvalues : ndarray
        Eigenvalues of the full loop linearised on the orbit (rotating frame).
    expected : ndarray
        The designed poles shifted by ``+- i Omega`` (both axes), as they must appear there.
    matched, extra : ndarray
        The eigenvalues nearest to ``expected``, and the rest (the internal mode(s)).
    pole_error : float
        ``max |matched - expected|``; ``cluster_error`` the same for cluster means, which a
        repeated pole keeps to first order (a triple pole spreads by eps^(1/3)).
    flow_modes : ndarray
        Eigenvalue(s) of the reduced drift flow at ``delta`` (independent route to ``extra``).
    equilibrium_residual : float
        ``|d xi/dt|`` at the orbit point: zero for a relative equilibrium; for ``pinv`` the
        drift itself.
    extra_curve : dict
        The extra mode(s) at several split angles across the family.
    """

    scenario: str
    loop: str
    allocator: str
    order: int
    gains: list[float]
    delta: float
    omega_ref: float
    system: control.StateSpace = field(repr=False)
    loop_tf: control.TransferFunction = field(repr=False)
    designed_poles: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray
    step: dict[str, float]
    margins: dict[str, float | None]
    eigenvalues: np.ndarray
    expected: np.ndarray
    matched: np.ndarray
    extra: np.ndarray
    pole_error: float
    cluster_error: float
    flow_modes: np.ndarray
    flow_rate: float
    equilibrium_residual: float
    extra_curve: dict[str, Any]
    real: RealLoop | None = field(default=None, repr=False)
    actuator_margins: list[dict[str, Any]] = field(default_factory=list)
    input_sensitivity: dict[str, Any] = field(default_factory=dict)
    input_disk_margin: dict[str, Any] = field(default_factory=dict)
    realism: dict[str, Any] = field(default_factory=dict)

    @property
    def closed_loop(self) -> control.StateSpace | None:
        """The full linearised loop about the orbit as a named ``control.StateSpace``
        (:class:`RealLoop`)."""
        return None if self.real is None else self.real.closed_loop

    @property
    def extra_mode(self) -> complex | None:
        """The internal mode along the family (the largest real part if there are two)."""
        if len(self.extra) == 0:
            return None
        return complex(self.extra[np.argmax(self.extra.real)])

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "order": self.order, "gains": self.gains, "delta": self.delta,
            "designed_poles": _cplx(self.designed_poles), "wn": self.wn, "zeta": self.zeta,
            "step": self.step, "margins": self.margins,
            "eigenvalues": _cplx(self.eigenvalues), "expected": _cplx(self.expected),
            "matched": _cplx(self.matched), "extra": _cplx(self.extra),
            "pole_error": self.pole_error, "cluster_error": self.cluster_error,
            "flow_modes": _cplx(self.flow_modes), "flow_rate": self.flow_rate,
            "equilibrium_residual": self.equilibrium_residual,
            "extra_curve": self.extra_curve,
            "design_margins_note": "margins of the designed chain L(s) = k(s)/s^n (the "
                                   "design's), not of the real loop",
            "real_loop": None if self.real is None else {
                "inputs": list(self.closed_loop.input_labels),
                "outputs": list(self.closed_loop.output_labels),
                "poles": _cplx(control.poles(self.closed_loop)),
                "actuator_margins": self.actuator_margins,
                "input_sensitivity_peak": self.input_sensitivity,
                "input_disk_margin": self.input_disk_margin,
                "realism_predictions": self.realism},
        })

    def plot(self, fig=None):
        """Pole map (designed, expected in the rotating frame, linearised) and |S(jw)|."""
        import matplotlib.pyplot as plt

        if fig is None:
            fig = plt.figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        p = self.designed_poles
        ax1.plot(p.real, p.imag, "kx", ms=9, label="designed")
        ax1.plot(self.expected.real, self.expected.imag, "C0+", ms=12,
                 label=r"designed $\pm i\Omega$")
        ax1.plot(self.matched.real, self.matched.imag, "C1o", mfc="none",
                 label="linearised loop")
        if len(self.extra):
            ax1.plot(self.extra.real, self.extra.imag, "C3s", mfc="none",
                     label="extra (split) mode")
        ax1.axvline(0, color="k", lw=0.5)
        ax1.axhline(0, color="k", lw=0.5)
        ax1.set_xlabel("Re s [rad/s]")
        ax1.set_ylabel("Im s [rad/s]")
        ax1.set_title(f"{self.scenario} + {self.allocator}, orbit at "
                      rf"$\delta$ = {self.delta:.3g}")
        ax1.legend(fontsize=8)
        w = np.logspace(-2, 2, 500)
        Lw = self.loop_tf(1j * w)
        ax2.loglog(w, np.abs(1 / (1 + Lw)), label="|S|")
        ax2.loglog(w, np.abs(Lw / (1 + Lw)), label="|T|")
        ax2.axhline(1.0, color="k", lw=0.5)
        ax2.set_xlabel(r"$\omega$ [rad/s]")
        ax2.set_ylabel("magnitude [-] (dimensionless)")
        ms = self.margins.get("Ms")
        ax2.set_title(f"one axis at the virtual input, Ms = {ms:.3g}" if ms else "loop")
        ax2.legend(fontsize=8)
        finish_layout(fig)
        return fig


def linear_analysis(scenario: str | Scenario, allocator: str | None = None, *,
                    delta: float = 0.0) -> LinearAnalysis:
    """Designed error dynamics and the linearisation of the full loop on the orbit.

    Parameters
    ----------
    scenario : str or Scenario
        ``"fl3"``, ``"gait"``, ``"fl4"`` or a loaded scenario (its ``controller.gains``).
    allocator : str, optional
        Registered allocator name; default the scenario's.
    delta : float
        Split angle of the orbit point to linearise about (0: equal thrusts).

    Returns
    -------
    LinearAnalysis
    """
    sc = resolve_scenario(scenario, allocator)
    require_relative_equilibria(sc, "the linear analysis")
    loop = sc.loop
    gains = check_gains(sc)
    sys = designed_system(gains)
    wn1, zeta1, _ = control.damp(sys, doprint=False)  # both axes: 2n entries
    p1 = np.roots(designed_polynomial(gains))
    Lsys = loop_transfer(gains)
    T = control.feedback(Lsys, 1)
    step = {k: float(v) for k, v in control.step_info(T).items()}
    gm, pm, sm, wpc, wgc, _wms = control.stability_margins(Lsys)
    # python-control's sm looks for a finite minimum of |1 + L|; for these loops the
    # distance to -1 is smallest only as w -> inf (|S| rises to 1), so it returns inf and
    # the peak is taken from the frequency response instead
    ms, wms = sensitivity_peak(Lsys)
    margins = {"gain_margin": float(gm), "phase_margin_deg": float(pm),
               "phase_crossover": float(wpc), "gain_crossover": float(wgc),
               "Ms": ms, "Ms_frequency": wms, "stability_margin": 1.0 / ms,
               "stability_margin_control": float(sm)}

    cl, fam = ClosedLoop(sc), Family.of(sc)
    W = fam.omega
    A, resid = _jacobian(cl, fam, delta, 0.0, 1e-5)
    eig = np.linalg.eigvals(A)
    expected = np.sort_complex(np.concatenate([p1 + 1j * W, p1 - 1j * W]))
    matched, extra = _match(eig, expected)
    pole_err = float(np.max(np.abs(matched - expected)))
    cl_err = _cluster_error(matched, expected)

    flow_modes, rate = _flow_modes(cl, fam, delta)
    curve = {"delta": [], "extra": []}
    if loop.split_order:
        for d in (np.array([0.0, 0.25, 0.5, 0.75, 0.9]) * fam.theta):
            Ad, _ = _jacobian(cl, fam, float(d), 0.0, 1e-5)
            _, ex = _match(np.linalg.eigvals(Ad), expected)
            curve["delta"].append(float(d))
            curve["extra"].append(_cplx(ex))
    rl = real_loop(sc, delta=delta)
    am = actuator_margins(rl)
    ms_in, w_in = input_sensitivity_peak(rl)
    wgrid = np.logspace(-3, 3, 1200)
    dm, dgm, dpm = input_disk_margin(rl, wgrid)
    from .sampled import realism_predictions

    lagged = [i for i in range(loop.n_input) if i != loop.tilt_input]
    pred = realism_predictions(rl, lagged)
    return LinearAnalysis(sc.name, loop.name, sc.allocator_name, loop.order, gains,
                          float(delta), W, sys, Lsys, p1, wn1, zeta1, step, margins, eig,
                          expected, matched, extra, pole_err, cl_err, flow_modes, rate,
                          float(np.linalg.norm(resid)), curve, rl, am,
                          {"peak": ms_in, "frequency": w_in,
                           "how": "max over a log grid 1e-3..1e3 rad/s of sigma_max "
                                  "(I + L_I(jw))^-1, L_I the loop broken at every actuator"},
                          {"disk_margin": float(dm), "disk_gain_margin": float(dgm),
                           "disk_phase_margin_deg": float(dpm),
                           "how": "balanced (skew 0) MIMO disk margin at the plant input, "
                                  "computed from the sensitivity: alpha = 1 / max_w "
                                  "sigma_max(S - I/2) (python-control's MIMO disk_margins "
                                  "needs slycot, not installed)"}, pred)


def _cluster_error(matched: np.ndarray, expected: np.ndarray) -> float:
    """Largest error of the mean of each group of equal expected eigenvalues."""
    err = 0.0
    done = np.zeros(len(expected), dtype=bool)
    for i, z in enumerate(expected):
        if done[i]:
            continue
        # np.roots spreads a repeated root by ~eps^(1/k): group generously
        grp = np.abs(expected - z) < 1e-3 * max(1.0, abs(z))
        done |= grp
        err = max(err, abs(np.mean(matched[grp]) - np.mean(expected[grp])))
    return float(err)


def _flow_modes(cl: ClosedLoop, fam: Family, delta: float) -> tuple[np.ndarray, float]:
    """Eigenvalues of the reduced flow on the family at ``delta`` and its rate there."""
    k = cl.loop.split_order
    if k == 0:
        return np.zeros(0, dtype=complex), 0.0
    h = 1e-6
    f0 = fam.flow(cl, delta)[0]
    fp = fam.flow(cl, delta + h)[0]
    fm = fam.flow(cl, delta - h)[0]
    if k == 1:
        return np.array([(fp - fm) / (2 * h)], dtype=complex), float(f0)
    gd = (fp - fm) / (2 * h)
    gv = (fam.flow(cl, delta, h)[0] - fam.flow(cl, delta, -h)[0]) / (2 * h)
    J = np.array([[0.0, 1.0], [gd, gv]])
    return np.linalg.eigvals(J).astype(complex), float(f0)


# --- python-control model of the real loop --------------------------------------------------

def check_gains(sc: Scenario) -> list[float]:
    """The scenario's gains, or :class:`ConfigError` if they do not make the design stable."""
    gains = [float(g) for g in sc.get("controller.gains")]
    roots = np.roots(designed_polynomial(gains))
    if not np.all(roots.real < 0):
        from tiltalloc.alloc.errors import ConfigError

        raise ConfigError(f"controller.gains={','.join(f'{g:g}' for g in gains)} do not make "
                          "s^n + k1 s^(n-1) + ... + kn Hurwitz (roots "
                          f"{', '.join(f'{complex(r):.3g}' for r in roots)}): the analyses "
                          "need a stable design; accepted: positive gains that satisfy the "
                          "Routh-Hurwitz conditions, e.g. 3,3,1 (fl3), 2,1 (gait), "
                          "8,24,32,16 (fl4)")
    return gains


@dataclass
class RealLoop:
    """The full loop linearised about the orbit (rotating frame), as python-control models.

    ``plant``: ``y' = A_p y + B_p du + B_f f`` with the allocated inputs held at the orbit's
    ``u0``; ``K``: the linearised control law (problem + allocator), ``du = K y``;
    ``closed_loop``: the loop closed, with named inputs (``f_x, f_y`` a force disturbance
    [N] in the rotating frame, ``d_<input>`` a perturbation added at each actuator input) and
    outputs (``e_px, e_py`` position error, ``psi`` split angle where the loop has one,
    ``omega1, omega2``).
    """

    A_p: np.ndarray
    B_p: np.ndarray
    B_f: np.ndarray
    K: np.ndarray
    A: np.ndarray
    B_u: np.ndarray
    C: np.ndarray
    D: np.ndarray
    u0: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    @property
    def closed_loop(self) -> control.StateSpace:
        return control.ss(self.A, np.hstack([self.B_f, self.B_u]), self.C, self.D,
                          states=list(self.state_names),
                          inputs=["f_x", "f_y"] + [f"d_{n}" for n in self.input_names],
                          outputs=list(self.output_names), name="real_loop")

    @property
    def plant(self) -> control.StateSpace:
        """The loop opened at every actuator: inputs ``d_<input>``, outputs the states."""
        return control.ss(self.A_p, self.B_p, np.eye(len(self.A_p)),
                          np.zeros((len(self.A_p), self.B_p.shape[1])),
                          states=list(self.state_names),
                          inputs=[f"d_{n}" for n in self.input_names],
                          outputs=list(self.state_names), name="plant")

    def broken_at(self, i: int) -> control.StateSpace:
        """The SISO loop broken at actuator ``i``, the others closed: negative-feedback
        form ``L_i = -K_i (sI - A_p - sum_{j != i} B_j K_j)^-1 B_i``."""
        A = self.A_p.copy()
        for j in range(self.B_p.shape[1]):
            if j != i:
                A = A + np.outer(self.B_p[:, j], self.K[j])
        return control.ss(A, self.B_p[:, [i]], -self.K[[i]], np.zeros((1, 1)))

    def input_loop(self) -> control.StateSpace:
        """The MIMO loop broken at the plant input: ``L_I = -K (sI - A_p)^-1 B_p``."""
        m = self.B_p.shape[1]
        return control.ss(self.A_p, self.B_p, -self.K, np.zeros((m, m)))

    def with_gain(self, i: int, k) -> np.ndarray:
        """Closed-loop matrix with actuator ``i``'s loop gain scaled by ``k`` (an array of
        gains gives the stack of matrices)."""
        dk = np.asarray(k, dtype=float) - 1.0
        return (self.A_p + self.B_p @ self.K
                + dk[..., None, None] * np.outer(self.B_p[:, i], self.K[i]))


def real_loop(scenario: str | Scenario, allocator: str | None = None, delta: float = 0.0,
              rel_step: float = 1e-6) -> RealLoop:
    """Linearise the full nonlinear loop (controller, allocator, plant) about the orbit of
    split ``delta``, by central differences in the rotating frame."""
    from tiltalloc.alloc.loops import dispatch as D

    from .frames import coordinate_names, to_world

    sc = resolve_scenario(scenario, allocator)
    require_relative_equilibria(sc, "the real-loop model")
    cl, fam = ClosedLoop(sc), Family.of(sc)
    loop = cl.loop
    t = 0.0
    y0 = from_world(loop, fam, fam.state(loop, delta, t), t)
    m = loop.n_input
    u0, _ = cl.control(t, to_world(loop, fam, y0, t))

    def speeds(y, du, closed=True):
        x = to_world(loop, fam, y, t)
        u = (cl.control(t, x)[0] if closed else u0) + du
        uu = np.zeros(3)
        uu[:m] = u
        return np.array(D.speeds(loop.code, x, uu, cl.P))

    def out(y, du):
        parts = [y[0:2]]
        if loop.split_order:
            parts.append(y[2 * loop.order:2 * loop.order + 1])
        parts.append(speeds(y, du))
        return np.concatenate(parts)

    def jac(fun, x0, scale):
        return central_jacobian(fun, x0, rel_step, scale)

    zu, zf = np.zeros(m), np.zeros(2)
    A = jac(lambda y: rotating_field(cl, fam, y, t), y0, 10.0)
    A_p = jac(lambda y: rotating_field(cl, fam, y, t, u=u0), y0, 10.0)
    B_p = jac(lambda du: rotating_field(cl, fam, y0, t, u=u0 + du), zu, 10.0)
    B_u = jac(lambda du: rotating_field(cl, fam, y0, t, du=du), zu, 10.0)
    B_f = jac(lambda f: rotating_field(cl, fam, y0, t, force=f), zf, 10.0)
    K = jac(lambda y: cl.control(t, to_world(loop, fam, y, t))[0], y0, 10.0)
    C = jac(lambda y: out(y, zu), y0, 10.0)
    Dm = np.hstack([np.zeros((C.shape[0], 2)), jac(lambda du: out(y0, du), zu, 10.0)])
    outs = ("e_px", "e_py") + (("psi",) if loop.split_order else ()) + ("omega1", "omega2")
    return RealLoop(A_p, B_p, B_f, K, A, B_u, C, Dm, np.asarray(u0, dtype=float),
                    coordinate_names(loop), tuple(loop.input_names), outs)


def _stable(A: np.ndarray, tol: float = 1e-7, skip: int = 0) -> bool:
    """Whether every eigenvalue of A but the ``skip`` nearest the origin (the loop's
    marginal split modes) has real part below ``tol``."""
    return bool(_stable_many(A[None], tol, skip)[0])


def _stable_many(As: np.ndarray, tol: float = 1e-7, skip: int = 0) -> np.ndarray:
    """:func:`_stable` of each matrix of the stack ``As`` (n, m, m), in one LAPACK call
    (numpy loops over the stack in C; each matrix gets the same routine as alone)."""
    ev = np.linalg.eigvals(As)
    if skip:
        ev = np.take_along_axis(ev, np.argsort(np.abs(ev), axis=1)[:, skip:], axis=1)
    if ev.shape[1] == 0:
        return np.ones(len(As), dtype=bool)
    return ev.real.max(axis=1) < tol


def marginal_modes(rl: RealLoop, tol: float = 1e-6) -> int:
    """How many eigenvalues of the closed loop lie on the imaginary axis (|Re| < tol, near
    the origin): pinv's split mode.  The gain scan leaves them out: they move by
    ~1e-4 per unit of gain, and which way says nothing of the loop's robustness."""
    ev = np.linalg.eigvals(rl.A)
    return int(np.sum((np.abs(ev.real) < tol) & (np.abs(ev) < 1e-3)))


def gain_scan(rl: RealLoop, i: int, k_max: float = 1e3, n: int = 1000
              ) -> dict[str, Any]:
    """Stability of the linearised loop with actuator i's gain scaled by k, from its
    eigenvalues: a grid of ``n`` gains on [0, 1] and ``n`` (log) on [1, k_max], each change
    of stability refined by bisection.

    Returns ``lower``/``upper`` (the edges of the stable interval around k = 1; 0 / inf if
    it reaches them), ``unstable`` (every unstable interval found on [0, k_max]) and
    ``marginal`` (marginal modes left out, :func:`marginal_modes`).
    """
    skip = marginal_modes(rl)

    def st(k):
        return _stable(rl.with_gain(i, k), skip=skip)

    def edge(a, b):  # st(a) != st(b)
        sa = st(a)
        for _ in range(60):
            mid = 0.5 * (a + b)
            if st(mid) == sa:
                a = mid
            else:
                b = mid
        return 0.5 * (a + b)

    if not st(1.0):
        return {"lower": math.nan, "upper": math.nan, "unstable": [], "marginal": skip}
    ks = np.concatenate([np.linspace(0.0, 1.0, n + 1), np.geomspace(1.0, k_max, n + 1)[1:]])
    flags = _stable_many(rl.with_gain(i, ks), skip=skip)
    edges = [edge(float(ks[j]), float(ks[j + 1])) for j in range(len(ks) - 1)
             if flags[j] != flags[j + 1]]
    lower = max([e for e in edges if e < 1.0], default=0.0)
    upper = min([e for e in edges if e > 1.0], default=math.inf)
    # the unstable intervals, from the grid's first point and the edges
    unstable, start = [], None if flags[0] else 0.0
    for e in edges:
        if start is None:
            start = e
        else:
            unstable.append([start, e])
            start = None
    if start is not None:
        unstable.append([start, math.inf])
    return {"lower": lower, "upper": upper, "unstable": unstable, "marginal": skip}


def gain_interval(rl: RealLoop, i: int, k_max: float = 1e3) -> tuple[float, float]:
    """The interval of loop gains ``k`` at actuator i around 1 for which the linearised
    loop stays stable, from its eigenvalues (:func:`gain_scan`; inf if beyond ``k_max``)."""
    g = gain_scan(rl, i, k_max)
    return g["lower"], g["upper"]


def actuator_margins(rl: RealLoop, omega=None) -> list[dict[str, Any]]:
    """Loop-at-a-time margins at each actuator (the loop broken at that input).

    ``gain_margin_upper``: the factor by which the actuator's gain may grow before the loop
    is unstable; ``gain_margin_lower``: the factor it may shrink to (a gain-*reduction*
    margin, < 1; 0 if the loop stays stable down to zero gain).  Both are stability
    boundaries from the closed loop's eigenvalues over a fine gain grid
    (:func:`gain_scan`), not from python-control's ``stability_margins``: its phase
    crossovers are the gains where a closed-loop pole is on the imaginary axis, but a pole
    may touch the axis there while another pair is already unstable, or a loop that is
    unstable on a window of gains (fl4 + gait at ddomega1: on (0.034, 0.147)) regains
    stability below it -- the bisection from k = 1 down to 0 that was used here missed
    such windows.  Each crossing is listed with whether it is a boundary (stability
    changes across it).  Disk margins from ``control.disk_margins`` (balanced, skew 0).
    """
    w = np.logspace(-3, 3, 1200) if omega is None else np.asarray(omega)
    out = []
    for i, name in enumerate(rl.input_names):
        Li = rl.broken_at(i)
        if not np.any(rl.K[i]):
            out.append({"input": name, "note": "the control law does not use this input"})
            continue
        gms, pms, sms, wpcs, wgcs, _ = control.stability_margins(Li, returnall=True)
        gms, pms = np.atleast_1d(gms), np.atleast_1d(pms)
        wpcs, wgcs = np.atleast_1d(wpcs), np.atleast_1d(wgcs)
        scan = gain_scan(rl, i)
        lo_f, hi_f = scan["lower"], scan["upper"]
        skip = scan["marginal"]
        crossings = []
        for g, wc in zip(gms, wpcs, strict=False):
            g = float(g)
            if not (math.isfinite(g) and g > 0):
                crossings.append({"gain": g, "frequency": float(wc), "boundary": False})
                continue
            a = _stable(rl.with_gain(i, g * (1 - 1e-4)), skip=skip)
            b = _stable(rl.with_gain(i, g * (1 + 1e-4)), skip=skip)
            crossings.append({"gain": g, "frequency": float(wc), "boundary": bool(a != b)})
        pm = float(np.min(np.abs(pms))) if len(pms) else math.inf
        dm, dgm, dpm = control.disk_margins(Li, w)
        sm_lo = [g for g in gms if g < 1.0]
        out.append({
            "input": name,
            "gain_margin_upper": hi_f,
            "gain_margin_lower": lo_f,
            "gain_interval_eig": [lo_f, hi_f],
            "unstable_gains": scan["unstable"],
            "marginal_modes_left_out": skip,
            "stability_margins_lower": float(max(sm_lo)) if sm_lo else 0.0,
            "phase_crossings": crossings,
            "phase_margin_deg": pm,
            "gain_crossover": float(wgcs[np.argmin(np.abs(pms))]) if len(pms) else None,
            "phase_crossovers": [float(v) for v in wpcs],
            "disk_margin": float(dm), "disk_gain_margin": float(dgm),
            "disk_phase_margin_deg": float(dpm),
        })
    return out


def _sensitivity(resp: np.ndarray) -> np.ndarray:
    """``(I + L(jw))^-1`` at every frequency of a (m, m, n_w) response, as (n_w, m, m)."""
    L = np.moveaxis(resp, 2, 0)
    return np.linalg.inv(np.eye(L.shape[1]) + L)


def _sigma_max(M: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix of the stack (the 2-norm)."""
    return np.linalg.svd(M, compute_uv=False)[:, 0]


def input_sensitivity_peak(rl: RealLoop, omega=None) -> tuple[float, float]:
    """Peak of ``sigma_max (I + L_I(jw))^-1`` at the plant input, and its frequency."""
    w = np.logspace(-3, 3, 1200) if omega is None else np.asarray(omega)
    Li = rl.input_loop()
    resp = np.asarray(control.frequency_response(Li, w).complex)  # (m, m, n_w)
    peaks = _sigma_max(_sensitivity(resp))
    j = int(np.argmax(peaks))
    return float(peaks[j]), float(w[j])


def input_disk_margin(rl: RealLoop, omega) -> tuple[float, float, float]:
    """Balanced (skew 0) MIMO disk margin at the plant input from the sensitivity:
    ``alpha = 1 / max_w sigma_max(S(jw) - I/2)`` (Seiler, Packard, Gahinet 2020), with the
    disk-based gain margin ``(2 + alpha)/(2 - alpha)`` and phase margin
    ``2 atan(alpha/2)`` [deg]."""
    w = np.asarray(omega)
    resp = np.asarray(control.frequency_response(rl.input_loop(), w).complex)
    m = resp.shape[0]
    top = float(np.max(_sigma_max(_sensitivity(resp) - 0.5 * np.eye(m))))
    alpha = 1.0 / top
    dgm = (2 + alpha) / (2 - alpha) if alpha < 2 else math.inf
    return alpha, dgm, math.degrees(2 * math.atan(alpha / 2))
