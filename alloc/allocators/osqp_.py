"""``qp-osqp``: the allocation QP through OSQP, used directly (not through qpsolvers).

Imported on first use of ``qp-osqp`` (the registry lists it from :mod:`.builtin` where
``osqp`` is installed).  The rules every library-backed allocator follows are in
:mod:`.library`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import osqp
import scipy.sparse as sp

from .library import QPAllocator


def _raise_if_interrupted(res) -> None:
    """OSQP installs its own SIGINT handler for the length of a solve and reports a Ctrl-C
    as the status OSQP_SIGINT instead of letting Python see it (a documented behaviour of
    its interrupt listener); without this the interrupt would be lost and the run go on."""
    if res.info.status_val == osqp.SolverStatus.OSQP_SIGINT:
        raise KeyboardInterrupt

__all__ = ["OSQPAllocator"]


class OSQPAllocator(QPAllocator):
    """The problem form through OSQP, set up once per input count, updated per call.

    OSQP gets the problem in its sparse least-squares form, over ``x = (u, z)`` with
    ``z = W_v (B u - nu)`` (the form OSQP's documentation recommends for least squares):

        minimise  ||z||^2 + eps ||W_u (u - u_p)||^2
        subject to  W_v B u - z = W_v nu,   lo <= u <= hi,

    i.e. ``P = diag(2 eps w_u^2, 2, 2)``, ``A = [[W_v B, -I], [I, 0]]``.  Written as
    ``P = 2 (B^T W_v^2 B + eps W_u^2)`` in ``u`` alone, the QP's Hessian has a
    condition number of ~1/eps along the null space of ``B``, where ADMM's
    termination criteria leave errors of ~1e-3; here the equality rows are always
    active, so solution polishing (an exact KKT solve on the detected active set) always
    runs.  The sparse pattern is fixed at setup; each call updates ``q``, ``l``, ``u``,
    ``Px`` and ``Ax``, warm-starts from the previous solution and solves with
    ``eps_abs = eps_rel = 1e-10``; if ADMM stalls, once more from a cold start at 1e-8
    without over-relaxation, accepted only when polishing succeeds.  Infinite bounds
    are passed as they are (OSQP maps them to its ``OSQP_INFTY``).  Otherwise the call
    counts as a failure.

    Extra option: ``osqp_settings`` (dict) overrides the settings.
    """

    settings: ClassVar[dict[str, Any]] = {
        "eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True,
        "warm_starting": True, "max_iter": 20_000, "verbose": False,
        "eps_prim_inf": 1e-12, "eps_dual_inf": 1e-12,
        # ADMM's and polishing's regularisations must sit well below the smallest
        # curvature 2 eps w_u^2 (down to ~1e-8 here); OSQP's defaults (sigma = delta =
        # 1e-6) leave errors of 1e-6 .. 1e-4 or stall ADMM until max_iter
        "sigma": 1e-12, "delta": 1e-12, "polish_refine_iter": 50,
    }
    retry_tolerance: ClassVar[float] = 1e-8

    def __init__(self, **options):
        super().__init__(**options)
        self._settings = {**self.settings, **dict(self.options.get("osqp_settings", {}))}
        self._solvers: dict[tuple[int, int], Any] = {}

    def reset(self) -> None:
        self._solvers.clear()

    @staticmethod
    def _pattern(n: int, m: int = 2) -> tuple[sp.csc_matrix, np.ndarray]:
        """``A``'s fixed pattern (values of ones) and, per ``B`` entry, its data index
        (``m`` objectives, ``n`` inputs: ``A`` is ``(m + n) x (n + m)``)."""
        rows = ([i for j in range(n) for i in range(m)] + list(range(m))
                + list(range(m, m + n)))
        cols = [j for j in range(n) for _ in range(m)] + list(range(n, n + m)) + list(range(n))
        A = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(m + n, n + m))
        A.sort_indices()
        # data index of B[i, j] (column j, row i) in CSC order
        idx = np.empty((m, n), dtype=np.int64)
        for j in range(n):
            start = A.indptr[j]
            for k in range(start, A.indptr[j + 1]):
                if A.indices[k] < m:
                    idx[A.indices[k], j] = k
        return A, idx

    def solve(self, B, nu, lo, hi, u_p, wv, wu, eps):
        m, n = B.shape
        Px = np.full(n + m, 2.0)
        Px[:n] = (2.0 * eps) * (wu * wu)
        q = np.zeros(n + m)
        q[:n] = -Px[:n] * u_p
        lo_x = np.empty(n + m)
        hi_x = np.empty(n + m)
        lo_x[:m] = hi_x[:m] = wv * nu
        lo_x[m:] = lo
        hi_x[m:] = hi
        entry = self._solvers.get((m, n))
        if entry is None:
            A, idx = self._pattern(n, m)
            A.data[:] = 0.0
            A.data[idx] = wv[:, None] * B
            for k in range(n, n + m):  # the -I of z, then the I of the bound rows
                A.data[A.indptr[k]:A.indptr[k + 1]] = -1.0
            for j in range(n):
                A.data[A.indptr[j + 1] - 1] = 1.0
            Ax = A.data.copy()
            s = osqp.OSQP()
            s.setup(sp.diags(Px, format="csc"), q, A, lo_x, hi_x, **self._settings)
            self._solvers[(m, n)] = entry = (s, idx, Ax)
        else:
            s, idx, Ax = entry
            Ax[idx] = wv[:, None] * B
            s.update(q=q, l=lo_x, u=hi_x, Px=Px, Ax=Ax)
        res = s.solve(raise_error=False)
        _raise_if_interrupted(res)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            # ADMM stalled short of 1e-10 (curvature ratios reach ~1e11 with eps = 1e-6
            # and small weights): once more from a cold start with a looser ADMM
            # tolerance, accepted only if OSQP's polishing (the exact KKT solve on the
            # detected active set) succeeds -- that, not ADMM, gives the accuracy
            # and without over-relaxation (alpha = 1), which un-stalls the cases seen
            s.update_settings(eps_abs=self.retry_tolerance, eps_rel=self.retry_tolerance,
                              alpha=1.0)
            s.warm_start(x=np.zeros(n + m), y=np.zeros(n + m))
            res = s.solve(raise_error=False)
            _raise_if_interrupted(res)
            s.update_settings(eps_abs=self._settings["eps_abs"],
                              eps_rel=self._settings["eps_rel"],
                              alpha=self._settings.get("alpha", 1.6))
            if (res.info.status_val != osqp.SolverStatus.OSQP_SOLVED
                    or res.info.status_polish != 1):
                return None
        return np.array(res.x[:n], dtype=float)
