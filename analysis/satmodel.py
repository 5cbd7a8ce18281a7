"""The saturated model ``x' = A x + B sat(K x)`` the saturation tools work on.

In the frame that rotates with the reference (:mod:`tiltalloc.analysis.frames`), the saturation
normalised to the level 1.

* **gait** (exact: a loop whose tilt is prescribed).  With ``phi = beta``,
  ``xi_p = R(-beta)(p - p_r)`` and ``xi_v = R(-beta)(v - v_r)``, the loop is exactly ::

      xi_p' = xi_v - Omega S xi_p,   xi_v' = (1/m) J_theta w - Omega S xi_v,
      w = max(q_ss + v, 0) - q_ss,   v = K x = -m J_theta^-1 (k2 xi_p + k1 xi_v)

  where ``q_ss`` is the orbit's squared speed: the clip ``q >= 0`` of the plant is a one-sided
  saturation of the feedback at ``-q_ss`` (and ``w_max^2 - q_ss`` above).
* **fl3 / fl4** (an approximation, said so in the result: the *designed chain*).  The chain of
  integrators in the world frame, with the feedback part of the virtual command saturated at
  ``rho / sqrt(2)`` per axis, where ``rho`` is how far the virtual command can move from the
  orbit's before the allocator meets a bound; the thrust cone adds the state limit
  ``|e_a| <= a_c sin(theta)`` (split held).  It leaves out the split mode and the allocator,
  so it is no certificate of the loop that runs: :mod:`tiltalloc.analysis.verify` says what holds.
* **the full linearised loop** (:func:`linearised_model`, FL3/FL4 and any loop whose orbit is
  asymptotically stable): the real loop's Jacobian about the orbit in the rotating frame
  (:func:`tiltalloc.analysis.realloop.real_loop`, split mode included) with the one constraint the
  plant
  really has, ``omega_i >= omega_min``, as a dead-zone on the linearised speed ::

      y' = A y - B_w dz(C_w y),   dz(v) = v - sat(v),   level omega_i* - omega_min

  ``C_w`` the speeds' rows of the linearised outputs, ``B_w`` how the speed the plant
  realises moves the rotating-frame field (the thrust of the plant's clip; the controller
  still sees the unclipped speed).  Written as ``A_cl = A``, ``K = C_w / level``,
  ``B = B_w level``, so that :func:`tiltalloc.analysis.roa.roa_ellipsoid` applies unchanged.  Still
  a linearisation: it proves nothing of the nonlinear loop by itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from tiltalloc.alloc.allocators.base import AllocationProblem
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop

from .frames import S90, Family, require_relative_equilibria, rot
from .realloop import real_loop

__all__ = ["SaturatedModel", "saturated_model", "linearised_model", "feasible_radius"]


@dataclass
class SaturatedModel:
    """``x' = A x + B sat(K x)``, saturation normalised to ``[lower, upper]`` per channel.

    ``scale`` is the physical saturation level per channel (``v_phys = scale * v``);
    ``exact`` says whether the model is the loop itself (gait) or an approximation.
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    state_names: tuple[str, ...]
    channel_names: tuple[str, ...]
    exact: bool
    description: str
    E: np.ndarray | None = None  # state constraint |E x| <= r (a disc), if any
    r: float = math.inf

    @property
    def n_channels(self) -> int:
        return self.B.shape[1]

    @property
    def A_cl(self) -> np.ndarray:
        return self.A + self.B @ self.K

    def channel_loop(self, i: int) -> control.StateSpace:
        """SISO loop seen by channel ``i`` (others closed linearly), negative feedback form.

        The loop is ``w_i = sat(v_i)``, ``v_i = G_i w_i``; python-control's convention is
        ``u = -F(y)``, ``y = H u``, hence ``H = -G_i``.
        """
        m = self.B.shape[1]
        A = self.A.copy()
        for j in range(m):
            if j != i:
                A = A + np.outer(self.B[:, j], self.K[j])
        return control.ss(A, self.B[:, [i]], -self.K[[i]], np.zeros((1, 1)))


def saturated_model(scenario: str | Scenario, allocator: str | None = None
                    ) -> tuple[SaturatedModel | None, str]:
    """The scenario's saturated model, or ``None`` and the reason there is none."""
    sc = resolve_scenario(scenario, allocator)
    require_relative_equilibria(sc, "the saturation analysis")
    fam = Family.of(sc)
    loop = sc.loop
    W = fam.beta(0.0)[1]
    k = np.asarray(sc.get("controller.gains"), dtype=float)
    n = len(k)
    Sk = np.kron(np.eye(n), W * S90)
    A = np.kron(np.eye(n, k=1), np.eye(2)) - Sk
    names = ("xi_px", "xi_py", "xi_vx", "xi_vy", "xi_ax", "xi_ay", "xi_jx", "xi_jy")[:2 * n]
    if loop.tilt_scheduled:
        Jm = fam.jm
        q_ss = np.linalg.solve(Jm, np.array([fam.a_c, 0.0]))
        wmax = sc.get("limits.omega_max")
        wmin = sc.get("limits.omega_min")
        lo_phys = wmin ** 2 - q_ss
        hi_phys = (wmax ** 2 - q_ss) if math.isfinite(wmax) else np.full(2, np.inf)
        scale = -lo_phys  # normalise the (nearer) lower limit to -1
        Kp = -np.linalg.solve(Jm, np.hstack([k[1] * np.eye(2), k[0] * np.eye(2)]))
        B = np.vstack([np.zeros((2, 2)), Jm @ np.diag(scale)])
        K = np.diag(1.0 / scale) @ Kp
        # the model is the loop when the allocator inverts B exactly and the plant clips;
        # a bounded allocator (qp, rpi) saturates inside its own solve instead
        exact = sc.allocator_name in ("pinv", "wpinv")
        desc = (f"gait loop, {'exact' if exact else 'approximate'}: one-sided saturation of "
                f"omega^2 at 0 (the plant's clip), level q_ss = {q_ss[0]:.6g} per propeller"
                + ("" if exact else f"; {sc.allocator_name} bounds q in its own solve"))
        return SaturatedModel(A, B, K, lo_phys / scale, hi_phys / scale, scale, names,
                              ("q1", "q2"), exact, desc), ""
    # fl3 / fl4: the designed chain, world frame (LTI there; both limits below are discs,
    # so rotation invariant), state order (p, v, a[, j]) in blocks of (x, y)
    A = np.kron(np.eye(n, k=1), np.eye(2))
    names = ("e_px", "e_py", "e_vx", "e_vy", "e_ax", "e_ay", "e_jx", "e_jy")[:2 * n]
    E = np.hstack([np.zeros((2, 4)), np.eye(2), np.zeros((2, 2 * n - 6))])
    r_cone = fam.a_c * math.sin(fam.theta)  # |a - a_r| <= a_c sin(theta) keeps q >= 0
    Kp = -np.hstack([k[n - 1 - i] * np.eye(2) for i in range(n)])
    cone = (f"acceleration error within {r_cone:.3g} m/s^2 (the thrust cone at the orbit's "
            "split, assumed held)")
    rho = feasible_radius(sc, fam)
    unit = "m/s^3" if n == 3 else "m/s^4"
    if not math.isfinite(rho):
        desc = (f"{loop.name} + {sc.allocator_name}, approximate: no input bound on the orbit "
                f"(the loop stays linear until a propeller stops); state limit: {cone}")
        A_lin = A + np.kron(np.eye(n)[:, -1:], np.eye(2)) @ Kp  # the loop, never saturated
        return SaturatedModel(A_lin, np.zeros((2 * n, 0)), np.zeros((0, 2 * n)), np.zeros(0),
                              np.zeros(0), np.zeros(0), names, (), False, desc, E,
                              r_cone), ""
    u0 = rho / math.sqrt(2.0)
    B = np.kron(np.eye(n)[:, -1:], np.eye(2)) * u0
    desc = (f"{loop.name} + {sc.allocator_name}, approximate: designed chain with the virtual "
            f"command's feedback saturated at {u0:.4g} {unit} per axis (worst-direction "
            f"distance {rho:.4g} {unit} to the allocator's first bound, / sqrt 2); state "
            f"limit: {cone}")
    return SaturatedModel(A, B, Kp / u0, -np.ones(2), np.ones(2), np.full(2, u0), names,
                          ("x", "y"), False, desc, E, r_cone), ""


def linearised_model(sc: Scenario, rl=None, split_limit: float = 0.9) -> SaturatedModel:
    """The full linearised loop about the orbit with the dead-zone ``omega >= omega_min``.

    Parameters
    ----------
    sc : Scenario
    rl : RealLoop, optional
        :func:`tiltalloc.analysis.realloop.real_loop` of ``sc`` (computed if not given).
    split_limit : float
        The split is kept within ``split_limit * theta`` (inside the family, where the start
        can be realised with both thrusts positive): the state limit ``|psi| <= r``.

    Returns
    -------
    SaturatedModel
        ``A_cl`` is the linearised loop's Jacobian; the channels are ``omega1, omega2``, each
        normalised to its distance to ``omega_min`` at the orbit.  The one-sided dead-zone is
        modelled as the symmetric one (its sector condition holds wherever the symmetric
        one's does, so the LMI stays valid for the one-sided clip, and conservative).
    """
    if rl is None:
        rl = real_loop(sc)
    loop, fam = sc.loop, Family.of(sc)
    cl = ClosedLoop(sc)
    x0 = fam.state(loop, 0.0, 0.0)
    u0 = cl.control(0.0, x0)[0]
    n = rl.A.shape[0]
    iw = [rl.output_names.index("omega1"), rl.output_names.index("omega2")]
    Cw = rl.C[iw]
    Bw = np.zeros((n, 2))
    if loop.split_order:
        # the speeds are states; the plant's clip acts on the thrust they give (the
        # acceleration rows of the field), not on what the controller reads
        ix = loop.index
        ws = np.array([x0[ix["omega1"]], x0[ix["omega2"]]])
        Rt = rot(-fam.beta(0.0)[0])
        for i in range(2):
            h = 1e-6 * ws[i]
            xp, xm = x0.copy(), x0.copy()
            xp[ix[f"omega{i + 1}"]] += h
            xm[ix[f"omega{i + 1}"]] -= h
            dp, dm = cl.derivative(0.0, xp, u0), cl.derivative(0.0, xm, u0)
            dv = np.array([dp[ix["vx"]] - dm[ix["vx"]], dp[ix["vy"]] - dm[ix["vy"]]])
            Bw[2:4, i] = Rt @ dv / (2.0 * h)
    else:
        # the inputs are the squared speeds q = omega^2: d q / d omega = 2 omega
        ws = np.sqrt(np.maximum(rl.u0[:2], 0.0))
        Bw = rl.B_u[:, :2] * (2.0 * ws)[None, :]
    wmin = max(float(sc.get("limits.omega_min")), 0.0)
    wmax = float(sc.get("limits.omega_max"))
    level = ws - wmin
    if np.any(level <= 0):
        raise ValueError(f"a propeller sits on omega_min at the orbit (omega = {ws})")
    upper = (wmax - ws) / level if math.isfinite(wmax) else np.full(2, np.inf)
    E, r = None, math.inf
    if loop.split_order:
        E = np.zeros((1, n))
        E[0, 2 * loop.order] = 1.0
        r = split_limit * fam.theta
    desc = (f"{loop.name} + {sc.allocator_name}: the full loop linearised about the orbit "
            f"(rotating frame, split mode included, {n} states), with the dead-zone omega_i >= "
            f"omega_min = {wmin:g} on the linearised speeds (level {level[0]:.4g}, "
            f"{level[1]:.4g} rad/s, modelled symmetric)"
            + (f"; split within {split_limit:g} theta" if E is not None else ""))
    return SaturatedModel(rl.A - Bw @ Cw, Bw * level[None, :], Cw / level[:, None],
                          -np.ones(2), upper, level, tuple(rl.state_names),
                          ("omega1", "omega2"), False, desc, E, r)


def feasible_radius(sc: Scenario, fam: Family, n_dir: int = 72, cap: float = 1e7) -> float:
    """Smallest distance, over directions, that nu can move before a bound becomes active."""
    cl = ClosedLoop(sc)
    x0 = fam.state(cl.loop, 0.0, 0.0)
    prob = cl.problem(0.0, x0)
    B, nu0, lo, hi, up = prob.B, prob.nu, prob.lo, prob.hi, prob.u_pref

    def free(v):
        res = cl.allocator.allocate(AllocationProblem(B, v, lo, hi, up, 0.0))
        u = np.asarray(res.u, dtype=float)
        # pinv-like methods ignore lo/hi, so only a status or an inexact solve is a bound
        exact = np.linalg.norm(B @ u - v) <= 1e-3 * (1.0 + np.linalg.norm(v))
        return res.status == 0 and exact

    best = math.inf
    for a in np.linspace(0, 2 * np.pi, n_dir, endpoint=False):
        d = np.array([math.cos(a), math.sin(a)])
        if free(nu0 + cap * d):
            continue
        lo_s, hi_s = 0.0, cap
        for _ in range(60):
            mid = 0.5 * (lo_s + hi_s)
            if free(nu0 + mid * d):
                lo_s = mid
            else:
                hi_s = mid
            if hi_s - lo_s < 1e-6 * hi_s:
                break
        best = min(best, lo_s)
    return best


