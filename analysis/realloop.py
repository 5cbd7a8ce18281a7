"""The full loop linearised about the orbit, as python-control models, and its margins.

:func:`real_loop` takes the Jacobian of the real nonlinear loop (controller, allocator,
plant) in the frame rotating with the reference, by central differences; :class:`RealLoop`
holds it as the open plant, the linearised control law and the closed loop, and the functions
below read gain intervals, per-actuator and disk margins and the input sensitivity from it.
:mod:`tiltalloc.analysis.linear` compares it with the design; :mod:`tiltalloc.analysis.sampled`
samples, delays and lags it.  The coordinates and what the Jacobian must show are in
``docs/theory/linear.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from tiltalloc.alloc.loops import dispatch as D
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop

from .frames import (
    Family,
    central_jacobian,
    coordinate_names,
    from_world,
    require_relative_equilibria,
    rotating_field,
    to_world,
)

__all__ = ["RealLoop", "real_loop", "actuator_margins", "gain_interval", "gain_scan",
           "marginal_modes", "input_sensitivity_peak", "input_disk_margin", "DEVIATION_GAIN"]

#: what the per-actuator gain margins perturb: a real actuator gain error also scales the
#: orbit's own input u* (a new orbit; the Floquet margins' whole-input gains compute that)
DEVIATION_GAIN = ("the deviation from the orbit's input, u = u* + g du on one actuator (u* "
                  "kept): on the orbit, not a real actuator gain error u -> g u")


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
            "perturbation": DEVIATION_GAIN,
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
