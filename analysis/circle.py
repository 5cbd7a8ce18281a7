"""The circle criterion (python-control has none), per channel of a saturated model.

For a sector ``[k1, k2]`` the loop is absolutely stable if ``H/(1 + k1 H)`` is stable and
``Re[(1 + k2 H)/(1 + k1 H)] > 0`` on the imaginary axis (Khalil, *Nonlinear Systems*,
Thm. 7.1, loop transformation to a strictly positive real ``Z``), evaluated on the frequency
response.  The global sector of a saturation is ``[0, 1]``; inside ``|v| <= V`` it is
``[1/V, 1]``.  A result for one channel holds with the other channels closed *linearly*: it
is local and per channel, not a statement about the loop with every channel saturating.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from tiltalloc.alloc.io import json_safe

__all__ = ["CircleCriterion", "circle_criterion", "largest_sector", "frequency_response"]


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
        return json_safe(self.__dict__.copy())


def frequency_response(H, w):
    """``H(jw)`` of a SISO system on the grid ``w`` [rad/s], as a complex vector.

    One batched solve of ``(jw I - A) x = B`` over the grid: python-control evaluates a
    state-space system one frequency at a time in Python, which made the circle
    criterion's bisection the saturation analysis's largest cost.  A grid point on a pole
    (a singular solve) or a MIMO system goes to python-control.
    """
    w = np.asarray(w, dtype=float).reshape(-1)
    Hs = control.ss(H)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (Hs.A, Hs.B, Hs.C, Hs.D))
    if B.shape[1] == 1 and C.shape[0] == 1:
        n = A.shape[0]
        if n == 0:
            return np.full(w.shape, complex(D[0, 0]))
        M = (1j * w)[:, None, None] * np.eye(n) - A
        try:
            X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (w.size, n, 1)))
        except np.linalg.LinAlgError:
            pass
        else:
            return (C @ X)[:, 0, 0] + D[0, 0]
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
        self.Hw = frequency_response(H, self.w)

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
            Hf = frequency_response(self.H, wf)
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


