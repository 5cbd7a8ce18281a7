"""Stability under saturation: describing function, circle criterion, region of attraction.

The saturated model
-------------------
All three tools work on one model, ``x' = A x + B sat(K x)`` in the frame that rotates with
the reference (see :mod:`analysis.linear`), with the saturation normalised to the level 1.

* **gait** (exact).  With ``phi = beta`` prescribed, ``xi_p = R(-beta)(p - p_r)`` and
  ``xi_v = R(-beta)(v - v_r)``, the loop is exactly ::

      xi_p' = xi_v - Omega S xi_p,   xi_v' = (1/m) J_theta w - Omega S xi_v,
      w = max(q_ss + v, 0) - q_ss,   v = K x = -m J_theta^-1 (k2 xi_p + k1 xi_v)

  where ``q_ss`` is the orbit's squared speed: the clip ``q >= 0`` of the plant is a one-sided
  saturation of the feedback at ``-q_ss`` (and ``w_max^2 - q_ss`` above).  ``S`` is the
  90-degree rotation.
* **fl3 / fl4** (an approximation, said so in the result).  The designed chain of integrators
  in the world frame (LTI there), with the feedback part of the virtual command saturated at
  ``rho / sqrt(2)`` per axis, where ``rho`` is how far the virtual command can move from the
  orbit's in its worst direction before the allocator meets a bound (``qp``'s rate bounds);
  the box of that half-width lies inside the disc of radius ``rho`` in any frame.  The thrust
  cone adds a state limit: with the split held at the orbit's, ``|e_a| <= a_c sin(theta)``
  keeps both ``q >= 0``; the ellipsoid is kept inside it.  An allocator without bounds
  (``pinv``, ``nullspace``) never saturates its input: the model is then the linear loop with
  the state limit only.  Both assumptions -- the allocator's bound set seen from the orbit,
  and a split that holds during the transient -- are what the simulation check tests; the
  latter fails for FL4 + ``pinv``, whose split rate is conserved (see :mod:`analysis.linear`).

Tools
-----
* Describing function, per channel (the other closed linearly), with python-control's
  ``describing_function_response``; the one-sided saturation's bias term is ignored (the
  standard first-harmonic approximation).
* Circle criterion (python-control has none): for a sector ``[k1, k2]`` the loop is absolutely
  stable if ``H/(1 + k1 H)`` is stable and ``Re[(1 + k2 H)/(1 + k1 H)] > 0`` on the imaginary
  axis (Khalil, *Nonlinear Systems*, Thm. 7.1, loop transformation to a strictly positive
  real ``Z``), evaluated on the frequency response.  The global sector of a saturation is
  ``[0, 1]``; inside ``|v| <= V`` it is ``[1/V, 1]``, so the smallest valid ``k1`` gives the
  amplitude up to which the criterion holds.
* Region of attraction: the ellipsoid ``x' W^-1 x <= 1`` of largest volume that satisfies the
  generalised sector condition ``psi(Kx)' T (psi(Kx) - G x) <= 0`` for ``|(K - G) x| <= 1``
  (Tarbouriech, Garcia, Gomes da Silva, Queinnec, *Stability and Stabilization of Linear
  Systems with Saturating Actuators*, 2011, Prop. 3.5; Hu & Lin 2001), with ``Y = G W`` and
  ``S = T^-1``::

      [[A_cl W + W A_cl',  B S - Y'], [S B' - Y, -2 S]] < 0,   A_cl = A + B K
      [[W, (K_i W - Y_i)'], [K_i W - Y_i, 1]] >= 0   for each channel i

  solved with cvxpy.  A symmetric saturation model is used for the one-sided clip: its sector
  condition holds wherever the symmetric one does, so the certificate is valid (and
  conservative).  The check: ``n_samples`` random initial errors inside the ellipsoid are
  flown in the full nonlinear loop (the compiled simulator), and along random directions the
  largest multiple of the ellipsoid that still converges is found by bisection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np

from tiltalloc.alloc import loops as L
from tiltalloc.alloc.allocators.base import AllocationProblem
from tiltalloc.alloc.scenario import Scenario
from tiltalloc.alloc.simulator import simulate

from .drift import ClosedLoop, Family, _clean, resolve_scenario
from .linear import _S, _jmat, _to_world

__all__ = ["SaturatedModel", "saturated_model", "circle_criterion", "CircleCriterion",
           "largest_sector", "describing_function_analysis", "roa_ellipsoid",
           "SaturationAnalysis", "saturation_analysis", "OneSidedSaturation"]


# --- model ----------------------------------------------------------------------------------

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
    fam = Family.of(sc)
    loop = sc.loop
    W = fam.omega
    k = np.asarray(sc.get("controller.gains"), dtype=float)
    n = len(k)
    Sk = np.kron(np.eye(n), W * _S)
    A = np.kron(np.eye(n, k=1), np.eye(2)) - Sk
    names = ("xi_px", "xi_py", "xi_vx", "xi_vy", "xi_ax", "xi_ay", "xi_jx", "xi_jy")[:2 * n]
    if loop.code == L.GAIT:
        Jm = _jmat(fam)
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
    rho = _feasible_radius(sc, fam)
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


def _feasible_radius(sc: Scenario, fam: Family, n_dir: int = 72, cap: float = 1e7) -> float:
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


# --- circle criterion -----------------------------------------------------------------------

@dataclass
class CircleCriterion:
    """Result of the circle criterion for one loop and one sector ``[k1, k2]``."""

    k1: float
    k2: float
    holds: bool
    shifted_stable: bool
    min_real: float
    omega_at_min: float
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return _clean(self.__dict__.copy())


def _freq(H, w):
    return np.asarray(control.frequency_response(H, w).complex).reshape(-1)


def circle_criterion(H, k1: float, k2: float, omega=None) -> CircleCriterion:
    """Circle criterion for ``u = -phi(y)``, ``y = H u``, ``phi`` in the sector ``[k1, k2]``.

    Parameters
    ----------
    H : control.LTI
        SISO loop (python-control's negative feedback convention).
    k1, k2 : float
        Sector bounds, ``k1 < k2``.
    omega : array_like, optional
        Frequency grid [rad/s]; default ``logspace(-4, 4, 8001)`` plus a refinement.

    Returns
    -------
    CircleCriterion
        ``holds`` if ``H/(1 + k1 H)`` is stable and
        ``Re[(1 + k2 H(jw)) / (1 + k1 H(jw))] > 0`` for every frequency on the grid.
    """
    return _Circle(H, omega).test(k1, k2)


class _Circle:
    """The frequency response of H evaluated once, tested for many sectors."""

    def __init__(self, H, omega=None):
        Hs = control.ss(H)
        self.H = H
        self.A, self.B, self.C, self.D = (np.asarray(M, dtype=float)
                                          for M in (Hs.A, Hs.B, Hs.C, Hs.D))
        self.refine = omega is None
        self.w = np.logspace(-4, 4, 8001) if omega is None else np.asarray(omega, dtype=float)
        self.Hw = _freq(H, self.w)

    def test(self, k1: float, k2: float) -> CircleCriterion:
        if not k2 > k1:
            raise ValueError("circle criterion needs k1 < k2")
        d = self.D[0, 0] if self.D.size else 0.0
        if abs(1.0 + k1 * d) < 1e-12:
            return CircleCriterion(k1, k2, False, False, -math.inf, math.nan,
                                   "1 + k1 D = 0: the shifted loop is not proper")
        # u = -k1 y shifts the loop: its closed loop must be stable (Z must be Hurwitz)
        Acl = self.A - k1 * self.B @ self.C / (1.0 + k1 * d)
        eig = np.linalg.eigvals(Acl) if Acl.size else np.zeros(0)
        stable = bool(np.all(eig.real < -1e-9))
        Z = (1.0 + k2 * self.Hw) / (1.0 + k1 * self.Hw)
        i = int(np.argmin(Z.real))
        wmin, zmin = float(self.w[i]), float(Z.real[i])
        if self.refine and stable and 0 < i < len(self.w) - 1:  # refine between neighbours
            wf = np.linspace(self.w[i - 1], self.w[i + 1], 201)
            Hf = _freq(self.H, wf)
            Zf = (1.0 + k2 * Hf) / (1.0 + k1 * Hf)
            j = int(np.argmin(Zf.real))
            wmin, zmin = float(wf[j]), float(Zf.real[j])
        zmin = min(zmin, float((1.0 + k2 * d) / (1.0 + k1 * d)))  # the point at infinity
        holds = stable and zmin > 0
        if not stable:
            why = f"H/(1 + {k1:g} H) is unstable (max Re pole {np.max(eig.real):.3g})"
        elif zmin <= 0:
            why = f"Re Z(jw) = {zmin:.3g} <= 0 at w = {wmin:.3g} rad/s"
        else:
            why = f"Z strictly positive real: min Re Z = {zmin:.3g} at w = {wmin:.3g} rad/s"
        return CircleCriterion(float(k1), float(k2), bool(holds), stable, zmin, wmin, why)


def largest_sector(H, k2: float = 1.0, k1_min: float = 1e-4) -> CircleCriterion | None:
    """Smallest ``k1`` in ``[0, k2)`` for which the criterion holds with ``[k1, k2]``.

    Tries ``k1 = 0`` (a global result for a saturation) first, then bisects ``log k1`` on
    ``[k1_min, k2)``; ``None`` if it holds for no sector reaching ``k2``.
    """
    c = _Circle(H)
    c0 = c.test(0.0, k2)
    if c0.holds:
        return c0
    hi = k2 * (1 - 1e-6)
    if not c.test(hi, k2).holds:
        return None
    lo = k1_min
    if c.test(lo, k2).holds:
        return c.test(lo, k2)
    while hi / lo > 1.001:
        mid = math.sqrt(lo * hi)
        if c.test(mid, k2).holds:
            hi = mid
        else:
            lo = mid
    return c.test(hi, k2)


# --- describing function --------------------------------------------------------------------

class OneSidedSaturation:
    """``clip(x, lower, upper)`` as a plain callable: python-control integrates its first
    harmonic numerically (its own saturation class assumes symmetry for the analytic DF)."""

    def __init__(self, lower: float, upper: float):
        self.lower, self.upper = float(lower), float(upper)

    def __call__(self, x):
        return np.clip(x, self.lower, self.upper)


def _nonlinearity(model: SaturatedModel, i: int):
    """Channel i's normalised saturation as python-control wants it."""
    lo, hi = model.lower[i], model.upper[i]
    if abs(lo + 1.0) < 1e-12 and abs(hi - 1.0) < 1e-12:
        return control.saturation_nonlinearity(1.0)
    return OneSidedSaturation(lo, hi if math.isfinite(hi) else 1e12)


def describing_function_analysis(model: SaturatedModel, amplitudes=None, omega=None
                                 ) -> list[dict[str, Any]]:
    """Predicted limit cycles per channel: ``H(jw) = -1/N(A)``, A in physical units."""
    A = np.logspace(0.0, 3.0, 150) if amplitudes is None else np.asarray(amplitudes)
    w = np.logspace(-3, 3, 1500) if omega is None else np.asarray(omega)
    out = []
    for i, name in enumerate(model.channel_names):
        H = model.channel_loop(i)
        F = _nonlinearity(model, i)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # poles on the imaginary axis: a Nyquist warning
            resp = control.describing_function_response(H, F, A, omega=w, warn_nyquist=False)
        cycles = []
        for amp, freq in resp.intersections:
            N = complex(control.describing_function(F, [amp])[0])
            # a limit cycle is stable if increasing A moves -1/N out of the encircled region;
            # for the intersection with a conditionally stable loop it is the unstable kind
            cycles.append({"amplitude": float(amp) * float(model.scale[i]),
                           "amplitude_normalised": float(amp), "frequency": float(freq),
                           "N": float(N.real)})
        out.append({"channel": name, "limit_cycles": cycles,
                    "predicted": bool(cycles), "open_loop_unstable_poles": int(np.sum(
                        np.linalg.eigvals(control.ss(H).A).real > 1e-9))})
    return out


# --- region of attraction -------------------------------------------------------------------

def roa_ellipsoid(model: SaturatedModel, margin: float = 1e-6) -> dict[str, Any]:
    """Largest-volume ellipsoid certified by the generalised sector condition (cvxpy).

    With no saturating channel it is the largest invariant ellipsoid of the linear loop;
    a state constraint ``|E x| <= r`` adds ``E W E' <= r^2 I``.  The LMIs are solved in
    coordinates scaled so that K (or A) has entries of order one, for the solver's sake.
    """
    import cvxpy as cp

    n, m = model.B.shape
    # diagonal scaling x = D z: the raw states span m .. m/s^4 and the level 1e2 .. 1e4
    if m:
        d = 1.0 / np.maximum(np.max(np.abs(model.K), axis=0), 1e-12)
    else:
        d = np.ones(n)
        if model.E is not None:
            d = np.where(np.any(model.E != 0, axis=0), model.r, 1.0)
    D, Di = np.diag(d), np.diag(1.0 / d)
    Acl = Di @ model.A_cl @ D
    B = Di @ model.B
    K = model.K @ D
    Wv = cp.Variable((n, n), symmetric=True)
    cons = []
    if m:
        Y = cp.Variable((m, n))
        s = cp.Variable(m)
        Sd = cp.diag(s)
        M1 = cp.bmat([[Acl @ Wv + Wv @ Acl.T, B @ Sd - Y.T], [Sd @ B.T - Y, -2 * Sd]])
        cons += [0.5 * (M1 + M1.T) << -margin * np.eye(n + m), s >= margin]
        for i in range(m):
            r = cp.reshape(K[i] @ Wv - Y[i], (1, n), order="C")
            M2 = cp.bmat([[Wv, r.T], [r, np.ones((1, 1))]])
            cons.append(0.5 * (M2 + M2.T) >> 0)
    else:
        M1 = Acl @ Wv + Wv @ Acl.T
        cons += [0.5 * (M1 + M1.T) << -margin * np.eye(n), Wv >> margin * np.eye(n)]
    if model.E is not None:
        Es = model.E @ D
        M3 = Es @ Wv @ Es.T
        cons.append(0.5 * (M3 + M3.T) << model.r ** 2 * np.eye(Es.shape[0]))
    if m == 0 and model.E is None:
        return {"status": "unbounded: no saturation and no state limit", "W": None}
    prob = cp.Problem(cp.Maximize(cp.log_det(Wv)), cons)
    status = "not solved"
    import warnings

    for solver in ("CLARABEL", "SCS"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=solver)
            status = prob.status
        except (cp.error.SolverError, ValueError):
            continue
        if status == "optimal":
            break
    if Wv.value is None:
        return {"status": status, "W": None}
    Wz = 0.5 * (Wv.value + Wv.value.T)
    out: dict[str, Any] = {"status": status, "solver": solver}
    # check the LMIs on the returned numbers (solvers work to a tolerance)
    if m:
        Sm = np.diag(s.value)
        M1v = np.block([[Acl @ Wz + Wz @ Acl.T, B @ Sm - Y.value.T],
                        [Sm @ B.T - Y.value, -2 * Sm]])
        out["lmi1_max_eig"] = float(np.max(np.linalg.eigvalsh(0.5 * (M1v + M1v.T))))
        out["lmi2_min_eig"] = min(float(np.min(np.linalg.eigvalsh(np.block(
            [[Wz, (K[i] @ Wz - Y.value[i])[:, None]],
             [(K[i] @ Wz - Y.value[i])[None, :], np.ones((1, 1))]])))) for i in range(m))
        out["G"] = (Y.value @ np.linalg.inv(Wz)) @ Di
    else:
        out["lmi1_max_eig"] = float(np.max(np.linalg.eigvalsh(Acl @ Wz + Wz @ Acl.T)))
    Wm = D @ Wz @ D
    out["W"] = Wm
    out["semi_axes"] = np.sqrt(np.maximum(np.linalg.eigvalsh(Wm), 0.0))
    out["log_det"] = float(np.linalg.slogdet(Wm)[1])
    # the largest position and velocity errors inside the ellipsoid (its projections)
    out["max_position_error"] = float(np.sqrt(np.max(np.linalg.eigvalsh(Wm[:2, :2]))))
    out["max_velocity_error"] = float(np.sqrt(np.max(np.linalg.eigvalsh(Wm[2:4, 2:4]))))
    return out


def _sample_in_ellipsoid(W: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    d = W.shape[0]
    z = rng.standard_normal((n, d))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    r = rng.random(n) ** (1.0 / d)
    Lc = np.linalg.cholesky(W)
    return (z * r[:, None]) @ Lc.T


def _initial_overrides(sc: Scenario, fam: Family, x: np.ndarray) -> dict[str, Any] | None:
    """Scenario initial values that realise the error x at t = 0, or None if none can.

    At t = 0 the rotating frame is the world frame, so x is also the world-frame error.
    """
    loop = sc.loop
    if loop.code != L.GAIT:
        # an acceleration the propellers cannot produce (q < 0) is not an initial state
        q = np.linalg.solve(_jmat(fam), np.array([fam.a_c, 0.0]) + x[4:6])
        if np.any(q <= 0):
            return None
    y = np.zeros(loop.n_state)
    y[:len(x)] = x  # psi (and psi') = 0: the split at the orbit's
    s0 = _to_world(loop, fam, y, 0.0)
    ov: dict[str, Any] = {"initial.position": [float(s0[0]), float(s0[1])],
                          "initial.velocity": [float(s0[2]), float(s0[3])]}
    if loop.code == L.GAIT:
        return ov
    ov["initial.omega"] = [float(s0[4]), float(s0[5])]
    if loop.code == L.FL3:
        ov["initial.alpha"] = float(s0[6])
    else:
        ov["initial.domega"] = [float(s0[6]), float(s0[7])]
        ov["initial.alpha"] = float(s0[8])
        ov["initial.dalpha"] = float(s0[9])
    return ov


def _converges(sc: Scenario, ov: dict[str, Any], duration: float, tol: float) -> bool:
    res = simulate(sc, duration=duration, every=50, overrides=ov)
    if not res.ok:
        return False
    err = res["err"]
    tail = err[res.t >= 0.8 * duration]
    return bool(np.all(np.isfinite(err)) and np.max(tail) < tol)


@dataclass
class SaturationAnalysis:
    """Describing function, circle criterion and certified region of attraction.

    Attributes
    ----------
    model_description : str
        What saturates and how it is modelled; ``exact`` whether the model is the loop.
    describing_function : list of dict
        Per channel: predicted limit cycles (amplitude in the channel's physical units,
        frequency) or none.
    circle : list of dict
        Per channel: the global sector ``[0, 1]`` result and the widest sector ``[k1, 1]`` for
        which the criterion holds, with the amplitude ``1/k1`` (physical units) it covers.
    ellipsoid : dict
        The LMI's ellipsoid: ``W`` (``x' W^-1 x <= 1``), semi-axes, solver status, LMI checks.
    verified_fraction : float
        Fraction of the ``n_samples`` initial errors inside the ellipsoid that converge in
        the full nonlinear loop.
    outside_scale : dict
        Largest multiple of the ellipsoid that still converges, along random directions:
        ``min``, ``median``, ``max``; per direction why the search ended (``limits``:
        ``diverged``, ``unrealisable`` or ``capped``) and the statistics of the directions
        that really diverged (``diverged_min``, ``diverged_median``).
    """

    scenario: str
    loop: str
    allocator: str
    applicable: bool
    reason: str
    exact: bool
    model_description: str
    state_names: tuple[str, ...]
    describing_function: list[dict[str, Any]]
    circle: list[dict[str, Any]]
    ellipsoid: dict[str, Any]
    n_samples: int
    n_converged: int
    n_rejected: int
    verified_fraction: float | None
    outside_scale: dict[str, Any]
    samples: np.ndarray = field(default=None, repr=False)
    converged: np.ndarray = field(default=None, repr=False)
    model: SaturatedModel | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        ell = dict(self.ellipsoid)
        for k in ("W", "G", "semi_axes"):
            if ell.get(k) is not None:
                ell[k] = np.asarray(ell[k]).tolist()
        return _clean({
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "applicable": self.applicable, "reason": self.reason, "exact": self.exact,
            "model": self.model_description, "state_names": list(self.state_names),
            "describing_function": self.describing_function, "circle": self.circle,
            "ellipsoid": ell, "n_samples": self.n_samples, "n_converged": self.n_converged,
            "n_rejected": self.n_rejected, "verified_fraction": self.verified_fraction,
            "outside_scale": self.outside_scale,
        })

    def plot(self, fig=None):
        """Ellipsoid (position projection) with the samples, and each channel's Nyquist."""
        import matplotlib.pyplot as plt

        if fig is None:
            fig = plt.figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        if not self.applicable or self.ellipsoid.get("W") is None:
            ax1.text(0.5, 0.5, self.reason or "no ellipsoid", ha="center", va="center",
                     wrap=True, fontsize=8, transform=ax1.transAxes)
        else:
            W = np.asarray(self.ellipsoid["W"])
            Wp = W[:2, :2]  # projection of the ellipsoid on the position error plane
            th = np.linspace(0, 2 * np.pi, 200)
            Lc = np.linalg.cholesky(Wp)
            e = Lc @ np.vstack([np.cos(th), np.sin(th)])
            ax1.plot(e[0], e[1], "k", label="certified ellipsoid")
            sc = self.outside_scale.get("median")
            if sc:
                ax1.plot(sc * e[0], sc * e[1], "k:", label=f"x{sc:.3g} (median converging)")
            if self.samples is not None:
                ok = self.converged.astype(bool)
                ax1.plot(self.samples[ok, 0], self.samples[ok, 1], "g.", ms=3,
                         label="converged")
                if np.any(~ok):
                    ax1.plot(self.samples[~ok, 0], self.samples[~ok, 1], "rx", ms=4,
                             label="not converged")
            ax1.set_xlabel(r"$\xi_{p,x}$ [m]")
            ax1.set_ylabel(r"$\xi_{p,y}$ [m]")
            ax1.legend(fontsize=7)
        ax1.set_title(f"{self.scenario} + {self.allocator}: region of attraction")
        if self.model is not None and self.model.n_channels:
            w = np.logspace(-3, 3, 2000)
            n_ch = self.model.n_channels
            for i, name in enumerate(self.model.channel_names):
                Hw = _freq(self.model.channel_loop(i), w)
                ax2.plot(Hw.real, Hw.imag, label=f"H {name}")
                ax2.plot(Hw.real, -Hw.imag, color=ax2.lines[-1].get_color(), lw=0.5)
                N = control.describing_function(_nonlinearity(self.model, i),
                                                np.logspace(0, 4, 200)).real
                # every locus lies on the real axis; loci that coincide are drawn a little
                # above and below it so that each one stays visible (the legend says so)
                off = 0.0 if n_ch == 1 else 0.5 * (i - (n_ch - 1) / 2)
                ax2.plot(-1.0 / N, np.full_like(N, off), lw=2.5, alpha=0.8,
                         color=ax2.lines[-1].get_color(), solid_capstyle="butt",
                         label=f"-1/N(A) {name}" + (f" (real; drawn at Im = {off:+g})"
                                                   if off else ""))
            ax2.set_xlim(-12, 4)
            ax2.set_ylim(-8, 8)
            ax2.set_xlabel("Re H(jω) [-]")
            ax2.set_ylabel("Im H(jω) [-]")
            ax2.legend(fontsize=7)
            ax2.set_title("channel loops and the describing function locus")
        else:
            ax2.text(0.5, 0.5, "no input saturation", ha="center", va="center",
                     transform=ax2.transAxes)
        fig.tight_layout()
        return fig


def saturation_analysis(scenario: str | Scenario, allocator: str | None = None,
                        n_samples: int = 200, seed: int = 0, *, n_directions: int = 16,
                        max_scale: float = 64.0, duration: float | None = None
                        ) -> SaturationAnalysis:
    """Describing function, circle criterion and a verified region of attraction.

    Parameters
    ----------
    scenario : str or Scenario
        ``"gait"`` (exact model), ``"fl3"``, ``"fl4"`` (approximate model) or a scenario.
    allocator : str, optional
        Registered allocator name; default the scenario's.
    n_samples : int
        Random initial errors inside the ellipsoid flown in the full nonlinear loop.
    seed : int
        Seed of the samples and directions.
    n_directions : int
        Directions along which the largest converging multiple of the ellipsoid is sought.
    max_scale : float
        Upper end of that search.
    duration : float, optional
        Length of each verification run [s]; default 40 / (pole magnitude) s.

    Returns
    -------
    SaturationAnalysis
    """
    sc = resolve_scenario(scenario, allocator)
    fam = Family.of(sc)
    model, reason = saturated_model(sc)
    if model is None:
        return SaturationAnalysis(sc.name, sc.loop.name, sc.allocator_name, False, reason,
                                  False, "", (), [], [], {}, 0, 0, 0, None, {})
    dfa = describing_function_analysis(model)
    circ = []
    for i, name in enumerate(model.channel_names):
        H = model.channel_loop(i)
        g = circle_criterion(H, 0.0, 1.0)
        best = largest_sector(H, 1.0)
        circ.append({"channel": name, "global": g.to_dict(),
                     "best_sector": None if best is None else best.to_dict(),
                     "valid_amplitude": (None if best is None else
                                         (math.inf if best.k1 == 0 else
                                          float(model.scale[i]) / best.k1))})
    ell = roa_ellipsoid(model)
    if ell.get("W") is not None:
        # where the scenario's own start (the paper's) lies: inside the certificate iff <= 1
        from .linear import _from_world

        x0 = _from_world(sc.loop, fam, sc.initial_state(), 0.0)[:model.A.shape[0]]
        ell["initial_level"] = float(x0 @ np.linalg.solve(ell["W"], x0))
    poles = np.abs(np.linalg.eigvals(model.A_cl).real)
    T = duration if duration is not None else 40.0 / max(float(np.min(poles)), 1e-3)
    tol = 1e-3
    rng = np.random.default_rng(seed)
    samples = np.zeros((0, model.A.shape[0]))
    conv = np.zeros(0, dtype=bool)
    rejected = 0
    outside: dict[str, Any] = {}
    if ell.get("W") is not None:
        W = ell["W"]
        keep, ok = [], []
        while len(keep) < n_samples and rejected < 20 * n_samples:
            x = _sample_in_ellipsoid(W, 1, rng)[0]
            ov = _initial_overrides(sc, fam, x)
            if ov is None:
                rejected += 1
                continue
            keep.append(x)
            ok.append(_converges(sc, ov, T, tol))
        samples = np.array(keep).reshape(-1, model.A.shape[0])
        conv = np.array(ok, dtype=bool)
        outside = _outside(sc, fam, W, rng, n_directions, max_scale, T, tol)
    n_ok = int(np.sum(conv))
    frac = n_ok / len(conv) if len(conv) else None
    return SaturationAnalysis(sc.name, sc.loop.name, sc.allocator_name, True, "", model.exact,
                              model.description, model.state_names, dfa, circ, ell,
                              len(conv), n_ok, rejected, frac, outside, samples, conv, model)


def _outside(sc: Scenario, fam: Family, W: np.ndarray, rng: np.random.Generator, n_dir: int,
             max_scale: float, T: float, tol: float) -> dict[str, Any]:
    """Largest converging multiple of the ellipsoid along random boundary directions.

    Each direction ends for one of three reasons, kept in ``limits``: ``diverged`` (the
    full loop lost the orbit just beyond), ``unrealisable`` (beyond, the initial
    acceleration error needs a negative thrust: the search cannot go further, so the value
    is only a lower bound of the true region) or ``capped`` (converged up to ``max_scale``).
    """
    Lc = np.linalg.cholesky(W)
    scales: list[float] = []
    limits: list[str] = []
    for _ in range(n_dir):
        z = rng.standard_normal(W.shape[0])
        xb = Lc @ (z / np.linalg.norm(z))  # on the ellipsoid's boundary

        def realisable(c: float, xb=xb) -> bool:
            return _initial_overrides(sc, fam, c * xb) is not None

        def ok(c: float, xb=xb) -> bool:
            ov = _initial_overrides(sc, fam, c * xb)
            return ov is not None and _converges(sc, ov, T, tol)

        if ok(max_scale) and all(ok(c) for c in np.geomspace(1.0, max_scale, 7)[1:-1]):
            # a converging far point says nothing of those in between: a ladder checks them
            scales.append(max_scale)
            limits.append("capped")
            continue
        lo, hi = 1.0, max_scale
        if not ok(lo):
            scales.append(0.0)
            limits.append("diverged" if realisable(lo) else "unrealisable")
            continue
        while hi / lo > 1.02:
            mid = math.sqrt(lo * hi)
            if ok(mid):
                lo = mid
            else:
                hi = mid
        scales.append(lo)
        limits.append("diverged" if realisable(hi) else "unrealisable")
    a = np.array(scales)
    lim = np.array(limits)
    div = a[lim == "diverged"]
    return {"min": float(a.min()), "median": float(np.median(a)), "max": float(a.max()),
            "n_directions": n_dir, "max_scale": max_scale,
            "n_diverged": int(len(div)), "n_unrealisable": int(np.sum(lim == "unrealisable")),
            "n_capped": int(np.sum(lim == "capped")),
            "diverged_min": float(div.min()) if len(div) else None,
            "diverged_median": float(np.median(div)) if len(div) else None,
            "scales": a.tolist(), "limits": limits}

