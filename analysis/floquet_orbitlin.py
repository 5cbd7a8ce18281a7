"""The loop linearised along its periodic orbit, split at the actuators (the margins' model).

``y' = A_p(t) y + B_p(t) du`` (the plant with the inputs held at the orbit's) and
``du = K(t) y`` (the control law), each at the Gauss nodes of :data:`MARGIN_STEPS` Magnus
steps over the period, from which :mod:`.floquet_margins` builds the sampled, delayed,
lagged or gain-scaled periodic loops and asks whether a multiplier leaves the unit circle.

- **Planar** (:class:`OrbitLinearisation`): in the rotating-frame chart of :mod:`.frames`,
  ``A_p``, ``B_p`` and ``K`` each by central differences of the field.
- **3-D** (:class:`OrbitLinearisation3D`): the actuator state ``a`` (rotor ``w = omega^2``
  and tilts) is part of the state and the loop's inputs are its rates ``a' = u`` (the
  allocator's output), which nothing else in the field sees: so ``K`` is the actuator rows
  of the field's Jacobian, ``A_p`` the Jacobian with those rows zeroed and ``B_p = [0; I]``.
  Linearised, as the orbit's monodromy is, along the true loop's run from the orbit's start,
  in the state scaled by the system's units (``w`` in the 1e4); a period's product is taken
  to the tangent space (3 attitude numbers) at the orbit's start before its multipliers.

The null-space multipliers of a neutral or drifting orbit (pinv) are set aside by matching
them to the unperturbed orbit's: they are what a perturbation does not destabilise.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import linear_sum_assignment

from .floquet_numerics import (
    GAUSS,
    expm_stack,
    field_jacobian,
    magnus_omega,
    one_blas_thread,
    ordered_product,
)
from .frames import from_world, is_relative_equilibrium, rotating_field, to_world

__all__ = ["OrbitLinearisation", "OrbitLinearisation3D", "linearise", "MARGINAL",
           "MARGIN_STEPS"]

MARGINAL = 1e-7      # as analysis.sampled: a rate below this per second is not growth
MARGIN_STEPS = 40    # Magnus steps of the margins' periodic systems
LAG_H = 1.0          # a Magnus (sub-)step spans at most this many motor time constants
LAG_SUBSTEPS = 32    # and a step at most this many sub-steps: the lag scan's floor
MAX_SUBSTEPS = 256   # any step's cap (a gain scan's far end); beyond, Magnus as it comes
CHUNK = 256          # sub-steps taken as one stack (in cache; 2048 was 1.4x slower)


def _substep_weights(s: int) -> np.ndarray:
    """Lagrange weights from a step's three Gauss nodes to the Gauss nodes of its ``s``
    sub-steps (the quadratic through the nodes: the order Magnus's exponent assumes)."""
    c = np.array(GAUSS)
    pts = ((np.arange(s)[:, None] + c[None, :]) / s).ravel()
    W = np.ones((len(pts), 3))
    for i in range(3):
        for j in range(3):
            if i != j:
                W[:, i] *= (pts - c[j]) / (c[i] - c[j])
    return W


class OrbitLinearisation:
    """The planar loop along its orbit split at the actuators: ``A_p, B_p, K`` at the
    nodes (module docstring)."""

    autonomous: bool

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
        self.times = self._nodes()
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
        self._set(np.array(Ap), np.array(Bp), np.array(K),
                  [i for i in range(m) if i != loop.tilt_input], list(loop.input_names))

    def _nodes(self) -> np.ndarray:
        h = self.T / self.steps
        return np.array([(k + c) * h for k in range(self.steps) for c in GAUSS])

    def _set(self, Ap, Bp, K, lagged, names) -> None:
        self.A_p, self.B_p, self.K = Ap, Bp, K
        self.n, self.m = Ap.shape[1], Bp.shape[2]
        self.lagged = lagged
        self.input_names = names
        self.base_null = self.res.null
        self.n_null = len(self.res.null)
        self._zoh: dict[tuple[float, float], tuple] = {}
        self._lag: dict[float, tuple[float, np.ndarray]] = {}

    def reduce(self, M: np.ndarray) -> np.ndarray:
        """A period's product in the chart whose eigenvalues are the multipliers (planar:
        the rotating frame's, already)."""
        return M

    # --- periodic systems ------------------------------------------------------------------
    def monodromy(self, mats: np.ndarray, stiff: float = 0.0) -> np.ndarray:
        """Sixth-order Magnus over one period of the node matrices ``mats`` (3 per step).

        ``stiff``: the fastest constant rate in them (a motor lag's ``1/tau``), with the
        step's own fastest mode ``max |eig(A)|`` at its middle node (a high gain's; at
        most MAX_SUBSTEPS sub-steps).  Magnus's exponent is accurate while ``h * rate``
        is small, whatever the other entries' size
        (the scaled 3-D loop has ``h |A|`` ~ 13 at 40 steps and converges: 0.999984, 0.9999987,
        0.99999995 for its neutral multiplier at 40, 60, 120 steps): so each step is cut into
        ``ceil(h * stiff / LAG_H)`` sub-steps on the quadratic through its three nodes, and a
        step of a constant system (the circle's rotating frame: its nodes differ by the
        differencing's rounding only) is one exact exponential of ``h A``.
        The exponential midpoint rule this replaces (taken wherever ``h |A| > 1``) made the
        3-D loop's neutral multiplier 0.942 and called a 20 ms lag stable in the null space
        where it is not (issue 23)."""
        h = self.T / self.steps
        n = mats.shape[1]
        A = mats.reshape(self.steps, 3, n, n)
        finite = np.all(np.isfinite(A), axis=(1, 2, 3))
        const = np.full(self.steps, True) if self.autonomous else (
            np.all(A[:, 0] == A[:, 1], axis=(1, 2)) & np.all(A[:, 1] == A[:, 2], axis=(1, 2)))
        # each step's fastest mode (a high gain on the deviation makes one), all at once
        with np.errstate(all="ignore"):
            ev = np.linalg.eigvals(np.where(finite[:, None, None], A[:, 1], 0.0))
        rho = np.where(finite, np.maximum(stiff, np.max(np.abs(ev), axis=1)), np.inf)
        subs = np.where(const, 1, np.where(
            np.isfinite(rho), np.clip(np.ceil(h * rho / LAG_H), 1, MAX_SUBSTEPS),
            MAX_SUBSTEPS)).astype(int)
        # the sub-steps' node triples in time order, a chunk of them at a time: their
        # exponents and exponentials as stacks (a constant step's triple is three equal
        # matrices, whose exponent is exactly h A)
        with one_blas_thread():
            return self._stacked(A, subs, const, h, n)

    def _stacked(self, A: np.ndarray, subs: np.ndarray, const: np.ndarray, h: float, n: int
                 ) -> np.ndarray:
        """The product of the steps' (sub-step) exponentials, a chunk of stacks at a time."""
        Phi = np.eye(n)
        chunk: list[np.ndarray] = []
        lengths: list[np.ndarray] = []

        def flush(Phi):
            if not chunk:
                return Phi
            T3 = np.concatenate(chunk)
            hh = np.concatenate(lengths)[:, None, None]
            chunk.clear()
            lengths.clear()
            with np.errstate(all="ignore"):
                Om = magnus_omega(hh, T3[:, 0], T3[:, 1], T3[:, 2])
            return ordered_product(expm_stack(Om), Phi)

        for k in range(self.steps):
            s = int(subs[k])
            if const[k]:
                # the middle node thrice: the exponent is exactly h A (the rotating frame's
                # nodes differ by rounding only, which Magnus's commutators would amplify
                # by (h |A|)^2 where a short motor lag makes h |A| ~ 1e3)
                chunk.append(np.repeat(A[k][1][None, None], 3, axis=1))
            elif s == 1:
                chunk.append(A[k][None])
            else:
                sub = np.einsum("pi,ijk->pjk", _substep_weights(s), A[k])
                chunk.append(sub.reshape(s, 3, n, n))
            lengths.append(np.full(s, h / s))
            if sum(len(c) for c in chunk) >= CHUNK:
                Phi = flush(Phi)
        return flush(Phi)

    def _split_null(self, M: np.ndarray, per: float) -> tuple[np.ndarray, np.ndarray]:
        """M's multipliers (in :meth:`reduce`'s chart): (those counted, those matched to the
        orbit's neutral null-space ones and set aside)."""
        mu = np.linalg.eigvals(self.reduce(M))
        if self.n_null and np.min(np.abs(self.base_null)) > 1.0 - 1e-3:
            ref = self.base_null ** (per / self.T)
            cost = np.abs(mu[:, None] - ref[None, :])
            r, _ = linear_sum_assignment(cost)
            return np.delete(mu, r), mu[r]
        return mu, mu[:0]

    def radius(self, M: np.ndarray, per: float) -> float:
        """Largest |mu| of M (in :meth:`reduce`'s chart) leaving out the multipliers matched
        to the orbit's null-space ones; ``per`` the time M spans (the marginal tolerance)."""
        if not np.all(np.isfinite(M)):
            return math.inf
        mu = self._split_null(M, per)[0]
        return float(np.max(np.abs(mu))) if len(mu) else 0.0

    def null_multipliers(self, M: np.ndarray, per: float | None = None) -> np.ndarray:
        """The multipliers :meth:`radius` sets aside (a neutral null space's), which a
        perturbation can move off the unit circle: pinv's, under a motor lag."""
        if not np.all(np.isfinite(M)):
            return np.full(self.n_null, np.nan)
        return self._split_null(M, self.T if per is None else per)[1]

    def lag_null(self, tau: float) -> np.ndarray:
        """The set-aside null-space multipliers of the loop with motor lag ``tau``."""
        self.lag_stable(tau)
        return self._lag[tau][1]

    def stable(self, M: np.ndarray, per: float) -> bool:
        return self.radius(M, per) < math.exp(MARGINAL * per)

    def closed(self, gain: np.ndarray | None = None) -> np.ndarray:
        G = np.ones(self.m) if gain is None else gain
        return self.A_p + np.einsum("tij,j,tjk->tik", self.B_p, G, self.K)

    def lag_stable(self, tau: float) -> bool:
        """The continuous loop with ``1/(tau s + 1)`` on each lagged input."""
        if tau not in self._lag:
            Aa, Ba, Ka = self._lagged(tau)
            M = self.monodromy(Aa + Ba @ Ka, stiff=1.0 / tau if tau > 0 else 0.0)
            self._lag[tau] = (self.radius(M, self.T), self.null_multipliers(M))
        return self._lag[tau][0] < math.exp(MARGINAL * self.T)

    @property
    def lag_floor(self) -> float:
        """The shortest motor time constant the lag scan reaches: periodic systems need
        ``h / (LAG_H tau)`` sub-steps a step, capped at LAG_SUBSTEPS (below, the lagged loop
        tends to the unlagged one as tau -> 0); the circle's none (exact exponentials)."""
        return 0.0 if self.autonomous else self.T / self.steps / (LAG_H * LAG_SUBSTEPS)

    def _lagged(self, tau: float):
        """The plant with the lags' states appended (``z' = (du - z) / tau``, the plant gets
        z on the lagged inputs) and the law on the plant's state only: (A, B, K) at the
        nodes.  ``tau = 0``: the plant itself."""
        if tau <= 0.0:
            return self.A_p, self.B_p, self.K
        n, m, lg = self.n, self.m, self.lagged
        k = len(lg)
        N = len(self.times)
        free = [i for i in range(m) if i not in lg]
        A = np.zeros((N, n + k, n + k))
        A[:, :n, :n] = self.A_p
        A[:, :n, n:] = self.B_p[:, :, lg]
        A[:, n:, n:] = -np.eye(k) / tau
        B = np.zeros((N, n + k, m))
        B[:, :n, free] = self.B_p[:, :, free]
        B[:, n + np.arange(k), lg] = 1.0 / tau
        K = np.zeros((N, m, n + k))
        K[:, :, :n] = self.K
        return A, B, K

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

    def _sample_maps(self, rate: float, tau: float):
        """Each sample's ZOH (Phi, Gamma) of the (lagged) plant at its middle and the law
        at its start, kept: the delay scan reuses one rate many times."""
        key = (rate, tau)
        if key not in self._zoh:
            if len(self._zoh) > 8:
                self._zoh.clear()
            h, n_s = self.samples(rate)
            A, B, K = self._lagged(tau)
            n, m = A.shape[1], self.m
            ts = np.arange(n_s) * h
            Ap, Bp, Ks = (self._interp(A, ts + 0.5 * h), self._interp(B, ts + 0.5 * h),
                          self._interp(K, ts))
            E = np.zeros((n_s, n + m, n + m))
            E[:, :n, :n] = Ap * h
            E[:, :n, n:] = Bp * h
            with one_blas_thread():
                Z = expm_stack(E)
            Phi, Gam = Z[:, :n, :n], Z[:, :n, n:]
            self._zoh[key] = (Phi, Gam, Ks, n_s * h)
        return self._zoh[key]

    def sampled_stable(self, rate: float, delay: int = 0, tau: float = 0.0) -> bool:
        """The loop sampled at ``rate`` [Hz] (ZOH), its law ``delay`` samples late (a chain
        of unit delays, exact), with a motor lag ``tau`` [s] (0: none)."""
        Phi, Gam, Ks, per = self._sample_maps(rate, tau)
        n, m = Phi.shape[1], self.m
        N = n + delay * m
        P = np.eye(N)
        with np.errstate(all="ignore"):
            for j in range(len(Phi)):
                if delay == 0:
                    P = (Phi[j] + Gam[j] @ Ks[j]) @ P
                    continue
                # state (x, u[k-1], .., u[k-d]): the oldest command reaches the plant, the
                # new one enters the chain; the product kept structured, O(n^2 N) a sample
                Q = np.empty_like(P)
                Q[:n] = Phi[j] @ P[:n] + Gam[j] @ P[N - m:]
                Q[n + m:] = P[n:N - m]
                Q[n:n + m] = Ks[j] @ P[:n]
                P = Q
        if not np.all(np.isfinite(P)):
            return False
        return self.stable(P, per)


class OrbitLinearisation3D(OrbitLinearisation):
    """The 3-D loop along its orbit split at the actuators (module docstring)."""

    def __init__(self, res, steps: int = MARGIN_STEPS):
        sysm = res.system
        self.res = res
        self.T = T = res.period
        self.steps = steps
        self.autonomous = False  # the vehicle flies level while the path turns
        self.system = sysm
        x0 = res.orbit_start
        sol = solve_ivp(sysm.field, (0.0, T), x0, method="DOP853", rtol=1e-11,
                        atol=1e-11 * sysm.scale, dense_output=True)
        self.times = self._nodes()
        iw = sysm.M.S_W
        D = sysm.scale
        Du = D[iw:]
        m = len(Du)
        Ap, K = [], []
        for t in self.times:
            J = field_jacobian(sysm.field, t, sol.sol(t), D)
            Js = J / D[:, None] * D[None, :]           # the state in the system's units
            K.append(Js[iw:].copy())                   # du = K dy: the allocator's rates
            Js[iw:] = 0.0                               # the plant with a' = u held
            Ap.append(Js)
        Bp = np.zeros((len(self.times), len(D), m))
        Bp[:, iw + np.arange(m), np.arange(m)] = 1.0    # a' = u (u in the same units)
        nr = sysm.nr
        self._set(np.array(Ap), Bp, np.array(K), list(range(nr)), sysm.input_names)
        E, Pm = sysm._tangent_maps(x0)
        # scaled full state -> tangent at x0: P D (.) D^-1 E
        self._E = E / D[:, None] * sysm.tscale[None, :]
        self._P = Pm * D[None, :] / sysm.tscale[:, None]

    def reduce(self, M: np.ndarray) -> np.ndarray:
        n, nt = self.n, self._P.shape[0]
        extra = len(M) - n
        P = np.zeros((nt + extra, n + extra))
        P[:nt, :n] = self._P
        P[nt:, n:] = np.eye(extra)
        E = np.zeros((n + extra, nt + extra))
        E[:n, :nt] = self._E
        E[n:, nt:] = np.eye(extra)
        return P @ M @ E


def linearise(res, steps: int = MARGIN_STEPS) -> OrbitLinearisation:
    """The linearisation of a :class:`~.floquet.FloquetResult`'s loop along its orbit
    (planar or 3-D)."""
    if hasattr(res.system, "cl"):
        return OrbitLinearisation(res, steps)
    return OrbitLinearisation3D(res, steps)
