"""The minimum-norm solutions of the general kernels (``pinv``, ``wpinv``, ``nullspace``).

``u = W^-1 (B W^-1)^+ r`` for an m x n ``B`` (:mod:`.general`'s problem form): by a
column-pivoted Householder QR of ``(B W^-1)^T`` where its factor proves full row rank at the
rank tolerance (:func:`qr_min_norm`, the fast path), else by a one-sided Jacobi SVD that
truncates at it (:func:`jacobi_min_norm`).  Both write into given arrays and allocate
nothing.
"""

from __future__ import annotations

import math

from .._jit import hot, inlined

__all__ = ["jacobi_min_norm", "qr_min_norm"]

_ORTH = 1e-15      # Jacobi: rows count as orthogonal below this cosine
_SWEEPS = 60


# --- the minimum-norm solutions: one-sided Jacobi SVD ------------------------------------------

@hot
def jacobi_min_norm(m, n, B, r, wu, weighted, tol, G, V, sig, u):
    """u = W^-1 (B W^-1)^+ r (truncated at tol * sigma_max); returns (rank, sweeps).

    The rows of G = B W^-1 are orthogonalised in place by plane rotations accumulated in V
    (``G_final = V^T G``): then ``B W^-1 = V Sigma U^T`` with the rows of ``G_final`` equal to
    ``sigma_i u_i^T``, and ``(B W^-1)^+ r = sum_i G_i (V_i^T r) / sigma_i^2``.
    """
    for i in range(m):
        for j in range(n):
            G[i, j] = B[i, j] / wu[j] if weighted else B[i, j]
        for k in range(m):
            V[i, k] = 1.0 if i == k else 0.0
    sweeps = 0
    for _ in range(_SWEEPS):
        sweeps += 1
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                a = 0.0
                bb = 0.0
                g = 0.0
                for j in range(n):
                    a += G[p, j] * G[p, j]
                    bb += G[q, j] * G[q, j]
                    g += G[p, j] * G[q, j]
                if g == 0.0 or abs(g) <= _ORTH * math.sqrt(a * bb):
                    continue
                rotated = True
                zeta = (bb - a) / (2.0 * g)
                if abs(zeta) > 1e150:
                    t = 0.5 / zeta
                else:
                    t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for j in range(n):
                    gp = G[p, j]
                    gq = G[q, j]
                    G[p, j] = c * gp - s * gq
                    G[q, j] = s * gp + c * gq
                for k in range(m):
                    vp = V[k, p]
                    vq = V[k, q]
                    V[k, p] = c * vp - s * vq
                    V[k, q] = s * vp + c * vq
        if not rotated:
            break
    smax = 0.0
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += G[i, j] * G[i, j]
        sig[i] = math.sqrt(s)
        smax = max(smax, sig[i])
    for j in range(n):
        u[j] = 0.0
    rank = 0
    if smax == 0.0:
        return 0, sweeps
    for i in range(m):
        if sig[i] <= tol * smax:
            continue
        rank += 1
        y = 0.0
        for k in range(m):
            y += V[k, i] * r[k]
        y /= sig[i] * sig[i]
        for j in range(n):
            u[j] += G[i, j] * y
    if weighted:
        for j in range(n):
            u[j] /= wu[j]
    return rank, sweeps


# --- the minimum-norm solution of a full-rank B: pivoted Householder QR --------------------------

@inlined
def qr_min_norm(m, n, B, r, wu, weighted, tol, Q, beta, y, piv, u):
    """u = W^-1 (B W^-1)^+ r from a column-pivoted Householder QR of C^T = (B W^-1)^T when
    that factor proves C of full row rank at ``tol``; returns False (u untouched) otherwise.

    With C^T P = Q R (P the row order of C), C u = r is R^T Q^T u = P^T r: u = Q [y; 0] with
    R^T y = P^T r, the minimum-norm solution, at ~1/6 the flops of the Jacobi SVD and with
    the accuracy of a QR (it follows cond(C), not its square).  Pivoted QR bounds the
    singular values (Faddeev, Kublanovskaya and Kublanovskaya 1968):
    sigma_min >= |r_mm| 3 / sqrt(4^m + 6 m - 1) and sigma_max <= sqrt(m) |r_11|, so
    ``|r_mm| / |r_11| > tol sqrt(m (4^m + 6 m - 1)) / 3`` guarantees
    sigma_min / sigma_max > tol, the Jacobi path's own rank test; every other B goes there.
    """
    if m > n:
        return False
    for i in range(m):
        piv[i] = i
        for j in range(n):
            Q[j, i] = B[i, j] / wu[j] if weighted else B[i, j]
    r11 = 0.0
    for k in range(m):
        # pivot: the remaining column of largest norm (rows k..n-1)
        best = -1.0
        bj = k
        for c in range(k, m):
            s2 = 0.0
            for j in range(k, n):
                s2 += Q[j, c] * Q[j, c]
            if s2 > best:
                best = s2
                bj = c
        if bj != k:
            for j in range(n):
                t = Q[j, k]
                Q[j, k] = Q[j, bj]
                Q[j, bj] = t
            t2 = piv[k]
            piv[k] = piv[bj]
            piv[bj] = t2
        norm = math.sqrt(best)
        if k == 0:
            r11 = norm
            if r11 == 0.0:
                return False
        if norm == 0.0:
            return False
        # Householder reflector v (stored in Q[k:, k]) with (I - beta v v^T) x = -sign(x_k) |x| e_k
        x0 = Q[k, k]
        alpha = -norm if x0 >= 0.0 else norm
        v0 = x0 - alpha
        Q[k, k] = v0
        vtv = v0 * v0 + best - x0 * x0
        beta[k] = 2.0 / vtv if vtv > 0.0 else 0.0
        for c in range(k + 1, m):
            d = 0.0
            for j in range(k, n):
                d += Q[j, k] * Q[j, c]
            d *= beta[k]
            for j in range(k, n):
                Q[j, c] -= d * Q[j, k]
        y[k] = alpha  # R's diagonal, kept until the solve
    bound = tol * math.sqrt(m * (4.0 ** m + 6.0 * m - 1.0)) / 3.0
    if abs(y[m - 1]) <= bound * r11:
        return False
    # R^T z = P^T r (forward substitution; R above the diagonal of Q, its diagonal in y)
    for k in range(m):
        s = r[piv[k]]
        for i in range(k):
            s -= Q[i, k] * u[i]
        u[k] = s / y[k]
    for j in range(m, n):
        u[j] = 0.0
    # u = H_0 ... H_{m-1} [z; 0]
    for k in range(m - 1, -1, -1):
        d = 0.0
        for j in range(k, n):
            d += Q[j, k] * u[j]
        d *= beta[k]
        for j in range(k, n):
            u[j] -= d * Q[j, k]
    if weighted:
        for j in range(n):
            u[j] /= wu[j]
    return True
