"""The 3-D loop's minimum-norm solve, specialised to its 6 output rows.

``u = W^-1 (B W^-1)^+ r`` for the 6 x n ``B = J`` of every stage of the ``pinv``, ``wpinv``
and ``nullspace`` runs: the column-pivoted Householder QR of ``C^T = (B W^-1)^T`` that
:func:`..allocators.minnorm.qr_min_norm` does, with the same full-rank proof, rewritten for
this one shape (measured in benchmarks/bench_simulator.py's 3-D stage):

- the factor is stored transposed (``Qt[c, j]`` = entry j of C^T's column c), so every
  reflector works along a contiguous row;
- the stage is latency-bound (each reflector waits on the last; a dot product of 8 is a
  chain of 8 dependent adds), so the dot products run on two accumulators, and the next
  step's pivot norms are summed inside the update that changes them, not in a pass of
  their own;
- the weights are divided out once, outside the loops, and ``beta = 1 / (|x| (|x| + |x_0|))``
  needs no cancelling subtraction.

The solver shared with the planar loops is untouched (their runs stay bit-identical); a B
this one does not prove of full rank goes to it, and on to the Jacobi SVD.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined

__all__ = ["min_norm6", "solve", "ROWS"]

ROWS = 6
#: the pivoted-QR bound of the proof: sigma_max / sigma_min <= this |r_11| / |r_66|
_BOUND = math.sqrt(ROWS * (4.0 ** ROWS + 6.0 * ROWS - 1.0)) / 3.0

@inlined
def min_norm6(n, B, r, wu, weighted, tol, Qt, beta, dg, cn, piv, u):
    """u[:n] = W^-1 (B W^-1)^+ r for a 6 x n B proved of full row rank at ``tol``; True.
    False (u not meaningful) when n < 6, a value is not finite, or the factor does not prove
    full rank (the caller then solves by the general kernels).

    Work arrays: ``Qt`` (6, >= n), ``beta``, ``dg``, ``cn`` (6), ``piv`` (6, int).  The proof
    is :func:`..allocators.minnorm.qr_min_norm`'s (pivoted QR bounds sigma_min below by
    |r_66| 3 / sqrt(4^6 + 35) and sigma_max above by sqrt(6) |r_11|), so both paths call the
    same B singular.
    """
    if n < ROWS:
        return False
    for i in range(ROWS):
        piv[i] = i
        s0 = 0.0
        s1 = 0.0
        if weighted:
            for j in range(n):
                Qt[i, j] = B[i, j] / wu[j]
        else:
            for j in range(n):
                Qt[i, j] = B[i, j]
        j = 0
        while j + 1 < n:
            a = Qt[i, j]
            b = Qt[i, j + 1]
            s0 += a * a
            s1 += b * b
            j += 2
        if j < n:
            s0 += Qt[i, j] * Qt[i, j]
        cn[i] = s0 + s1
    r11 = 0.0
    for k in range(ROWS):
        bj = k
        best = cn[k]
        for c in range(k + 1, ROWS):
            if cn[c] > best:
                best = cn[c]
                bj = c
        if bj != k:
            for j in range(n):
                t = Qt[k, j]
                Qt[k, j] = Qt[bj, j]
                Qt[bj, j] = t
            t2 = piv[k]
            piv[k] = piv[bj]
            piv[bj] = t2
            cn[bj] = cn[k]
        norm = math.sqrt(best)
        if k == 0:
            r11 = norm
        if norm == 0.0 or not math.isfinite(norm):
            return False
        x0 = Qt[k, k]
        alpha = -norm if x0 >= 0.0 else norm
        Qt[k, k] = x0 - alpha
        bk = 1.0 / (norm * (norm + abs(x0)))
        beta[k] = bk
        dg[k] = alpha
        for c in range(k + 1, ROWS):
            d0 = 0.0
            d1 = 0.0
            j = k
            while j + 1 < n:
                d0 += Qt[k, j] * Qt[c, j]
                d1 += Qt[k, j + 1] * Qt[c, j + 1]
                j += 2
            if j < n:
                d0 += Qt[k, j] * Qt[c, j]
            dd = (d0 + d1) * bk
            Qt[c, k] -= dd * Qt[k, k]
            s0 = 0.0
            s1 = 0.0
            j = k + 1
            while j + 1 < n:
                q0 = Qt[c, j] - dd * Qt[k, j]
                q1 = Qt[c, j + 1] - dd * Qt[k, j + 1]
                Qt[c, j] = q0
                Qt[c, j + 1] = q1
                s0 += q0 * q0
                s1 += q1 * q1
                j += 2
            if j < n:
                q0 = Qt[c, j] - dd * Qt[k, j]
                Qt[c, j] = q0
                s0 += q0 * q0
            cn[c] = s0 + s1
    if abs(dg[ROWS - 1]) <= tol * _BOUND * r11:
        return False
    # R^T z = P^T r (R[i, k] = Qt[k, i] above the diagonal); the reciprocals first, off the
    # substitution's chain of dependent steps
    for k in range(ROWS):
        cn[k] = 1.0 / dg[k]
    for k in range(ROWS):
        s = r[piv[k]]
        for i in range(k):
            s -= Qt[k, i] * u[i]
        u[k] = s * cn[k]
    for j in range(ROWS, n):
        u[j] = 0.0
    for k in range(ROWS - 1, -1, -1):
        d0 = 0.0
        d1 = 0.0
        j = k
        while j + 1 < n:
            d0 += Qt[k, j] * u[j]
            d1 += Qt[k, j + 1] * u[j + 1]
            j += 2
        if j < n:
            d0 += Qt[k, j] * u[j]
        dd = (d0 + d1) * beta[k]
        for j in range(k, n):
            u[j] -= dd * Qt[k, j]
    if weighted:
        for j in range(n):
            u[j] /= wu[j]
    for j in range(n):
        if not math.isfinite(u[j]):
            return False
    return True


@hot
def _solve_py(B, r, wu, weighted, tol, Qt, V, piv, u):
    return min_norm6(B.shape[1], B, r, wu, weighted, tol, Qt, V[0], V[1], V[2], piv, u)


def solve(B: np.ndarray, r: np.ndarray, weights: np.ndarray | None = None,
          tol: float = 1e-10) -> tuple[bool, np.ndarray]:
    """(proved, u): :func:`min_norm6` on a 6 x n ``B`` from Python (``u`` is meaningful only
    when ``proved``); ``weights`` the input weights W (``wpinv``), none for ``pinv``."""
    B = np.ascontiguousarray(B, dtype=float)
    n = B.shape[1]
    wu = np.ones(n) if weights is None else np.ascontiguousarray(weights, dtype=float)
    u = np.zeros(n)
    ok = _solve_py(B, np.ascontiguousarray(r, dtype=float), wu, weights is not None,
                   float(tol), np.zeros((ROWS, n)), np.zeros((3, ROWS)),
                   np.zeros(ROWS, dtype=np.int64), u)
    return bool(ok), u
