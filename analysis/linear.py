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

from tiltalloc.alloc import loops as L
from tiltalloc.alloc.scenario import Scenario

from .drift import ClosedLoop, Family, _clean, _flow, resolve_scenario

__all__ = ["LinearAnalysis", "linear_analysis", "designed_polynomial", "designed_system",
           "loop_transfer", "rotating_jacobian", "sensitivity_peak"]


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


# --- the full loop in the rotating frame ----------------------------------------------------

def _rot(b: float) -> np.ndarray:
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, -s], [s, c]])


_S = np.array([[0.0, -1.0], [1.0, 0.0]])


def _jmat(fam: Family) -> np.ndarray:
    """(1/m) J_theta: disc-frame acceleration per unit q (the vehicle model, eq. 3-5)."""
    return fam.vehicle.j_theta() / fam.mass


def _ref(fam: Family, t: float) -> np.ndarray:
    """Rows: position, velocity, acceleration, jerk, snap of the circle at t."""
    return fam.reference.evaluate(t)


def _kin(loop: L.Loop, fam: Family, x: np.ndarray, dx: np.ndarray | None):
    """True acceleration, jerk (FL4 or with dx) and snap (FL4 with dx) of the plant.

    Written from the vehicle model, not from the controller's ``B``: a wrong effectiveness
    in the controller (``paper_eq27``) must show in the linearisation, not be assumed away.
    """
    one_r = 1.0 - fam.r
    Jm = _jmat(fam)
    if loop.code == L.FL3:
        w, dw = x[4:6], None if dx is None else dx[4:6]
        phi, dphi = one_r * x[6], None if dx is None else one_r * dx[6]
        ddw = ddphi = None
    else:
        w, dw = x[4:6], x[6:8]
        phi, dphi = one_r * x[8], one_r * x[9]
        ddw = None if dx is None else dx[6:8]
        ddphi = None if dx is None else one_r * dx[9]
    wp = np.maximum(w, 0.0)  # clipped thrust; the orbit is far from the limit anyway
    R = _rot(phi)
    q = wp ** 2
    a = R @ Jm @ q
    j = sn = None
    if dw is not None:
        dq = 2.0 * wp * dw
        b = R @ Jm @ dq
        j = dphi * _S @ a + b
        if ddw is not None:
            ddq = 2.0 * dw ** 2 + 2.0 * wp * ddw
            # d/dt (phi' S a + R J q') = phi'' S a + phi' S j + phi' S b + R J q''
            sn = ddphi * _S @ a + dphi * _S @ j + dphi * _S @ b + R @ Jm @ ddq
    return a, j, sn


def _to_world(loop: L.Loop, fam: Family, y: np.ndarray, t: float) -> np.ndarray:
    """World state from error coordinates (see :func:`_from_world`)."""
    W = fam.omega
    one_r = 1.0 - fam.r
    b = W * t
    Rb = _rot(b)
    ref = _ref(fam, t)
    x = np.empty(loop.n_state)
    x[0:2] = ref[0] + Rb @ y[0:2]
    x[2:4] = ref[1] + Rb @ y[2:4]
    if loop.code == L.GAIT:
        return x
    Jm = _jmat(fam)
    a = ref[2] + Rb @ y[4:6]
    if loop.code == L.FL3:
        psi = y[6]
    else:
        psi, dpsi = y[8], y[9]
    phi = b - psi
    q = np.linalg.solve(Jm, _rot(-phi) @ a)
    w = np.sqrt(np.maximum(q, 0.0))
    x[4:6] = w
    if loop.code == L.FL3:
        x[6] = phi / one_r
        return x
    j = ref[3] + Rb @ y[6:8]
    dphi = W - dpsi
    dq = np.linalg.solve(Jm, _rot(-phi) @ (j - dphi * _S @ a))
    x[6:8] = dq / (2.0 * w)
    x[8] = phi / one_r
    x[9] = dphi / one_r
    return x


def _from_world(loop: L.Loop, fam: Family, x: np.ndarray, t: float) -> np.ndarray:
    """Error coordinates in the rotating frame.

    ``y = (R(-beta) e_p, R(-beta) e_v, [R(-beta) e_a, [R(-beta) e_j]], psi, [psi'])`` with
    ``e = actual - reference`` and ``psi = beta - phi`` (the split angle on the orbit).  In
    these coordinates the error block is exactly the designed one (rotated) at every point of
    the family, equilibrium or not, so the eigenvalues separate cleanly.
    """
    W = fam.omega
    one_r = 1.0 - fam.r
    b = W * t
    Rt = _rot(-b)
    ref = _ref(fam, t)
    n = loop.n_state
    y = np.empty(n)
    y[0:2] = Rt @ (x[0:2] - ref[0])
    y[2:4] = Rt @ (x[2:4] - ref[1])
    if loop.code == L.GAIT:
        return y
    a, j, _ = _kin(loop, fam, x, None)
    y[4:6] = Rt @ (a - ref[2])
    if loop.code == L.FL3:
        y[6] = b - one_r * x[6]
        return y
    y[6:8] = Rt @ (j - ref[3])
    y[8] = b - one_r * x[8]
    y[9] = W - one_r * x[9]
    return y


def _rotating_field(cl: ClosedLoop, fam: Family, y: np.ndarray, t: float) -> np.ndarray:
    """d y / dt of the full closed loop in rotating error coordinates (autonomous: any t)."""
    loop = cl.loop
    W = fam.omega
    one_r = 1.0 - fam.r
    x = _to_world(loop, fam, y, t)
    dx = cl.field(t, x)
    ref = _ref(fam, t)
    Rt = _rot(-W * t)
    d = np.empty_like(y)
    d[0:2] = y[2:4] - W * _S @ y[0:2]
    d[2:4] = Rt @ (dx[2:4] - ref[2]) - W * _S @ y[2:4]
    if loop.code == L.GAIT:
        return d
    _, j, sn = _kin(loop, fam, x, dx)
    d[4:6] = Rt @ (j - ref[3]) - W * _S @ y[4:6]
    if loop.code == L.FL3:
        d[6] = W - one_r * dx[6]
        return d
    d[6:8] = Rt @ (sn - ref[4]) - W * _S @ y[6:8]
    d[8] = y[9]
    d[9] = -one_r * dx[9]
    return d


def rotating_jacobian(scenario: str | Scenario, allocator: str | None = None,
                      delta: float = 0.0, t: float = 0.0,
                      rel_step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian of the full closed loop at the orbit point of split ``delta``, rotating frame.

    Returns ``(A, residual)``: the central-difference Jacobian and ``d xi/dt`` at the point
    (zero for an exact relative equilibrium; the drift for ``pinv``).
    """
    sc = resolve_scenario(scenario, allocator)
    cl, fam = ClosedLoop(sc), Family.of(sc)
    return _jacobian(cl, fam, delta, t, rel_step)


def _jacobian(cl: ClosedLoop, fam: Family, delta: float, t: float,
              rel_step: float) -> tuple[np.ndarray, np.ndarray]:
    loop = cl.loop
    x0 = fam.state(loop, delta, t)
    xi0 = _from_world(loop, fam, x0, t)
    n = len(xi0)
    A = np.empty((n, n))
    for j in range(n):
        h = rel_step * max(1.0, abs(xi0[j]))
        e = np.zeros(n)
        e[j] = h
        A[:, j] = (_rotating_field(cl, fam, xi0 + e, t)
                   - _rotating_field(cl, fam, xi0 - e, t)) / (2 * h)
    return A, _rotating_field(cl, fam, xi0, t)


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

    @property
    def extra_mode(self) -> complex | None:
        """The internal mode along the family (the largest real part if there are two)."""
        if len(self.extra) == 0:
            return None
        return complex(self.extra[np.argmax(self.extra.real)])

    def to_dict(self) -> dict[str, Any]:
        return _clean({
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
        fig.tight_layout()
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
    loop = sc.loop
    gains = [float(g) for g in sc.get("controller.gains")]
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
    if loop.code != L.GAIT:
        for d in (np.array([0.0, 0.25, 0.5, 0.75, 0.9]) * fam.theta):
            Ad, _ = _jacobian(cl, fam, float(d), 0.0, 1e-5)
            _, ex = _match(np.linalg.eigvals(Ad), expected)
            curve["delta"].append(float(d))
            curve["extra"].append(_cplx(ex))
    return LinearAnalysis(sc.name, loop.name, sc.allocator_name, loop.order, gains,
                          float(delta), W, sys, Lsys, p1, wn1, zeta1, step, margins, eig,
                          expected, matched, extra, pole_err, cl_err, flow_modes, rate,
                          float(np.linalg.norm(resid)), curve)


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
    code = cl.loop.code
    if code == L.GAIT:
        return np.zeros(0, dtype=complex), 0.0
    h = 1e-6
    f0 = _flow(cl, fam, delta)[0]
    fp = _flow(cl, fam, delta + h)[0]
    fm = _flow(cl, fam, delta - h)[0]
    if code == L.FL3:
        return np.array([(fp - fm) / (2 * h)], dtype=complex), float(f0)
    gd = (fp - fm) / (2 * h)
    gv = (_flow(cl, fam, delta, h)[0] - _flow(cl, fam, delta, -h)[0]) / (2 * h)
    J = np.array([[0.0, 1.0], [gd, gv]])
    return np.linalg.eigvals(J).astype(complex), float(f0)
