"""The designed dynamics and the real loop linearised on the orbit, compared.

Under exact linearisation each axis's position error obeys the designed polynomial
``d(s) = s^n + k1 s^(n-1) + ... + kn``; broken at the virtual input each axis is
``L(s) = (k1 s^(n-1) + ... + kn) / s^n``, whose margins and sensitivity peak describe the
design's robustness.  :func:`linear_analysis` sets them beside the real loop linearised about
the orbit (:mod:`tiltalloc.analysis.realloop`): where the allocator solves ``B u = nu``
exactly its eigenvalues are the designed poles shifted by ``+- i Omega``, plus the split's
modes.  The derivation (coordinates, why the Jacobian is block triangular, how an inexact
allocator spreads a repeated pole) is in ``docs/theory/linear.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from scipy.optimize import linear_sum_assignment, minimize_scalar

from tiltalloc.alloc.errors import ConfigError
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
from .realloop import (
    RealLoop,
    actuator_margins,
    input_disk_margin,
    input_sensitivity_peak,
    real_loop,
)
from .sampled import realism_predictions

__all__ = ["LinearAnalysis", "linear_analysis", "designed_polynomial", "designed_system",
           "loop_transfer", "rotating_jacobian", "sensitivity_peak", "check_gains"]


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
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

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


CONTINUOUS_LOOP = {"motor.time_constant": 0.0, "controller.rate": 0.0, "controller.delay": 0,
                   "controller.sampled": False}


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
    # the continuous loop with ideal motors: the lag's states (and a sampled controller)
    # are not part of the loop linearised here; their boundaries are its realism predictions
    sc = sc.with_overrides(CONTINUOUS_LOOP)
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


def check_gains(sc: Scenario) -> list[float]:
    """The scenario's gains, or :class:`ConfigError` if they do not make the design stable."""
    gains = [float(g) for g in sc.get("controller.gains")]
    roots = np.roots(designed_polynomial(gains))
    if not np.all(roots.real < 0):
        raise ConfigError(f"controller.gains={','.join(f'{g:g}' for g in gains)} do not make "
                          "s^n + k1 s^(n-1) + ... + kn Hurwitz (roots "
                          f"{', '.join(f'{complex(r):.3g}' for r in roots)}): the analyses "
                          "need a stable design; accepted: positive gains that satisfy the "
                          "Routh-Hurwitz conditions, e.g. 3,3,1 (fl3), 2,1 (gait), "
                          "8,24,32,16 (fl4)")
    return gains
