"""A user's allocator in one file: the split-holding preference plus a redistributed
pseudo-inverse, in plain numpy.

It solves ``B u = nu`` with the input nearest the loop's split-holding preference ``u_pref``
(``u = u_pref + B^+ (nu - B u_pref)``, the null-space method), then fixes every input that
lands outside ``[lo, hi]`` at that bound and re-solves for the others, until none is outside.
So it keeps omega inside its limits and holds the thrust split; it says so with the two
claims below, and the conformance battery checks exactly those (see test_my_allocator.py).
"""

import numpy as np

from tiltalloc import AllocationResult, Allocator, Status, register


def _min_norm(Bf, r):
    """The least-norm least-squares solution of ``Bf x = r`` (``Bf`` has two rows)."""
    G = Bf @ Bf.T
    det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
    if det > 1e-12 * (G[0, 0] + G[1, 1]) ** 2:  # full row rank: x = Bf^T G^-1 r
        y = np.array([G[1, 1] * r[0] - G[0, 1] * r[1], G[0, 0] * r[1] - G[1, 0] * r[0]]) / det
        return Bf.T @ y
    return np.linalg.lstsq(Bf, r, rcond=None)[0]  # rank one (or zero): least squares


@register("held-rpi", description="null-space preference + redistributed pinv (numpy)")
class HeldSplitRedistributed(Allocator):
    honours_limits = True  # u stays in [lo, hi]: omega stays inside its limits
    holds_split = True     # the null-space part of u_pref is kept: no state drift

    def allocate(self, problem):
        B, nu, lo, hi, up = problem.B, problem.nu, problem.lo, problem.hi, problem.u_pref
        n = problem.n
        if lo.shape != (n,) or np.any(lo > hi) or np.any(np.isnan(lo) | np.isnan(hi)):
            # no input meets an empty (or NaN) box: hold each at its middle, say so
            mid = np.where(np.isfinite(lo + hi), 0.5 * (lo + hi), 0.0)
            return AllocationResult(np.nan_to_num(mid), Status.FALLBACK)
        if not (np.all(np.isfinite(B)) and np.all(np.isfinite(nu))
                and np.all(np.isfinite(up))):
            return AllocationResult(np.clip(np.zeros(n), lo, hi), Status.NONFINITE)
        u = np.clip(up, lo, hi)
        fixed = np.zeros(n, dtype=bool)
        for _ in range(n):
            free = ~fixed
            # the free inputs: nearest u_pref among those that give B u = nu (least squares)
            r = nu - B[:, fixed] @ u[fixed] - B[:, free] @ up[free]
            u[free] = up[free] + _min_norm(B[:, free], r)
            out = free & ((u < lo) | (u > hi))
            if not out.any():
                break
            u[out] = np.clip(u[out], lo[out], hi[out])
            fixed |= out
            if fixed.all():
                break
        u = np.clip(u, lo, hi)
        return AllocationResult(u, Status.AT_BOUND if fixed.any() else Status.OK)
