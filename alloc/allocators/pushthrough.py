"""The fast path of the general ``qp``: Härkegård's active set on a tiny SPD system per working set.

With ``n_F`` free inputs (the set F) and the others held at ``x_W``, the working-set
subproblem of

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2

is, for ``d = u_F - p_F`` and ``r = nu - B_W x_W - B_F p_F``, with ``V = W_v^2``,
``D = W_F^-2``:

* ``n_F > m``: the m x m "push-through" system ``G y = r``,
  ``G = B_F D B_F^T + eps V^-1``, then ``d = D B_F^T y`` (the planar kernel's ``_eqp``,
  any m);
* ``n_F <= m``: the ``n_F x n_F`` normal system ``H d = B_F^T V r``,
  ``H = B_F^T V B_F + eps W_F^2``.

Both are symmetric positive definite for any B since eps > 0, and at most m x m (8 x 8).
The matrix is formed afresh for each working set (``n_F m^2 / 2`` products, so the result is
a function of the working set alone: a warm start reproduces the cold solve bit for bit) and
factorised by a hand-written ``L D L^T``; each solve is then two products with
``X = L^-1`` (kept: the condition bound below needs it) and one with ``D^-1``.  Where the
bound exceeds :data:`KAPPA_REFINE` = 1e3, one step of iterative refinement follows, its
residual computed from B, the weights and eps, never from the formed matrix (for the
push-through form, the residual of the augmented system ``eps V^-1 y + B_F d = r``,
``d = D B_F^T y``; for the normal form, ``B_F^T V (r - B_F d) - eps W_F^2 d``).  The
Cholesky solve has a relative error of about ``c kappa u`` (``kappa`` the condition number
of the Jacobi-scaled matrix, u = 1.1e-16); a refinement step multiplies it by the same
factor, so one step leaves ``(c kappa u)^2`` plus the rounding of the residual, the level of
a QR solve, while ``c kappa u`` is well below 1.  Below the 1e3 bound the step is left out:
the single solve is then within ``k kappa u`` <= 1e-12 (relative) of the subproblem's
solution, and the multipliers, which see that error only through ``A_F (d - d*)`` (about
``sqrt(kappa) u`` relative, <= 3e-14 with k <= 8), stay below their 1e-13 sign tolerance,
so the working sets visited are those of the refined solve.

The condition is bounded from the Cholesky factor: with ``S = diag(G)^-1/2``,
``kappa_2(S G S) <= tr(S G S) tr((S G S)^-1) = m sum_i G_ii (G^-1)_ii`` (at most m^2
times too large), ``(G^-1)_ii`` the squared norm of column i of ``L^-1``.  Above
:data:`KAPPA_MAX` = 1e8 (then ``c kappa u`` may exceed ~1e-7, and its square the 1e-14
that QR reaches; also where a pivot is not positive) the fast path stops and reports it:
the caller continues from the same feasible point and working set with the QR active set
of :mod:`.general`, whose accuracy follows ``cond(A)`` instead.  On the wls-alloc cases
(``cond(H) <= 4e5`` by their choice of eps) the fast path never stops.
"""

from __future__ import annotations

import math

from .._jit import hot, inlined

__all__ = ["KAPPA_MAX", "KAPPA_REFINE", "REL", "gram_core", "gram_solve", "join_bound",
           "N_GRAM_VEC"]


@inlined
def join_bound(block, ub, lo, hi, wset, x):
    """The blocking input joins the working set at the bound it met (the step towards ``ub``
    was cut there); both general active-set solvers share this."""
    if ub[block] < lo[block]:
        wset[block] = -1
        x[block] = lo[block]
    else:
        wset[block] = 1
        x[block] = hi[block]


KAPPA_MAX = 1e8
"""Bound on the scaled condition estimate above which the QR path takes over."""
KAPPA_REFINE = 1e3
"""Bound on the scaled condition estimate above which a solve is refined (module docstring)."""
REL = 1e-13
"""Multiplier sign tolerance, relative (the QR path's, see :mod:`.general`)."""

# rows of the vector work array ``gv`` (each of length >= max(m, n))
G_R, G_Y, G_T, G_S, G_EV, G_R0, G_UB, G_DW, G_EW, G_W = range(10)
N_GRAM_VEC = 10

STOPPED, CONVERGED, NEED_QR = 0, 1, -1


@inlined
def _spd_factor(k, T, c0, gd):
    """``L D L^T`` of the SPD matrix in the lower triangle of T[:k, :k], and ``X = L^-1``
    (unit lower) strictly below the diagonal of T[:k, c0:c0 + k]; ``gd`` the matrix's
    diagonal.  Returns the bound ``k sum_i G_ii (G^-1)_ii`` on the scaled condition number
    (``(G^-1)_ii = sum_q X_qi^2 / D_q``), -1 on a pivot <= 0.

    T[:k, :k] ends with L strictly below the diagonal, L D strictly above (transposed) and
    D^-1 on it.  Solves go through X (:func:`_spd_solve`): two products with short
    dependency chains instead of two substitutions, and X is needed for the bound anyway."""
    for j in range(k):
        dj = T[j, j]
        for q in range(j):
            dj -= T[j, q] * T[q, j]
        if not dj > 0.0:
            return -1.0
        inv = 1.0 / dj
        T[j, j] = inv
        for i in range(j + 1, k):
            t = T[i, j]
            for q in range(j):
                t -= T[i, q] * T[q, j]
            T[j, i] = t
            T[i, j] = t * inv
    for i in range(k):
        for r in range(i + 1, k):
            t = -T[r, i]
            for q in range(i + 1, r):
                t -= T[r, q] * T[q, c0 + i]
            T[r, c0 + i] = t
    kap = 0.0
    for a in range(k):
        acc = T[a, a]
        for q in range(a + 1, k):
            acc += T[q, c0 + a] * T[q, q] * T[q, c0 + a]
        kap += gd[a] * acc
    return k * kap


@inlined
def _spd_solve(k, T, c0, v, w, out):
    """out <- G^-1 v = X^T D^-1 X v from :func:`_spd_factor` (``w``: k scratch entries)."""
    for q in range(k):
        acc = v[q]
        for i in range(q):
            acc += T[q, c0 + i] * v[i]
        w[q] = acc * T[q, q]
    for a in range(k):
        acc = w[a]
        for q in range(a + 1, k):
            acc += T[q, c0 + a] * w[q]
        out[a] = acc


# The normal system's size n_F changes with the working set; for n_F <= 4 these pass it as a
# compile-time constant, so LLVM unrolls the factorisation and the solves (measured 1.1-1.3x
# on the wls-alloc cases, where most working sets end with 1 to 4 free inputs).

@inlined
def _factor_small(k, T, gd):
    """:func:`_spd_factor` with ``c0 = k``."""
    if k == 1:
        return _spd_factor(1, T, 1, gd)
    if k == 2:
        return _spd_factor(2, T, 2, gd)
    if k == 3:
        return _spd_factor(3, T, 3, gd)
    if k == 4:
        return _spd_factor(4, T, 4, gd)
    return _spd_factor(k, T, k, gd)


@inlined
def _solve_small(k, T, v, w, out):
    """:func:`_spd_solve` with ``c0 = k``."""
    if k == 1:
        _spd_solve(1, T, 1, v, w, out)
    elif k == 2:
        _spd_solve(2, T, 2, v, w, out)
    elif k == 3:
        _spd_solve(3, T, 3, v, w, out)
    elif k == 4:
        _spd_solve(4, T, 4, v, w, out)
    else:
        _spd_solve(k, T, k, v, w, out)


@hot
def gram_core(m, n, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx):
    """Härkegård's active set from the feasible ``x`` and working set ``wset`` (-1 at lo,
    0 free, +1 at hi; ``lo == hi`` is pinned, never released), each working set solved as in
    the module docstring.  Work arrays: ``Bs`` (>= 3m x n), ``T`` (>= m x 2m), ``gv`` the
    ``N_GRAM_VEC`` vectors (length >= max(m, n)), ``idx`` (n ints).

    Returns ``(code, iterations)``: ``CONVERGED`` (1), ``STOPPED`` (0, the cap reached) or
    ``NEED_QR`` (-1: a working set too ill-conditioned for this path; ``x`` and ``wset``
    are the feasible state to continue from, ``iterations`` those spent)."""
    r = gv[G_R]
    y = gv[G_Y]
    t = gv[G_T]
    s = gv[G_S]
    ev = gv[G_EV]
    r0 = gv[G_R0]
    ub = gv[G_UB]
    dw = gv[G_DW]
    ew = gv[G_EW]
    w = gv[G_W]
    # per problem: D = W_u^-2, eps W_u^2, B D, V B (rows m..2m-1 of Bs), eps V^-1,
    # r0 = nu - B p, and F = B D with the fixed columns zeroed (rows 2m..3m-1): the sums over
    # the free inputs run over all n columns of F, in the same order and to the same value
    # as over the free ones (a zero term adds nothing), with no index look-ups, unrolled
    # where n is a compile-time constant
    for j in range(n):
        dw[j] = 1.0 / (wu[j] * wu[j])
        ew[j] = eps * (wu[j] * wu[j])
    for a in range(m):
        v = wv[a] * wv[a]
        ev[a] = eps / v
        acc = nu[a]
        for j in range(n):
            Bs[a, j] = B[a, j] * dw[j]
            Bs[m + a, j] = B[a, j] * v
            Bs[2 * m + a, j] = Bs[a, j] if wset[j] == 0 else 0.0
            acc -= B[a, j] * p[j]
        r0[a] = acc
    F = Bs[2 * m:]
    # the free inputs in increasing order (so that each matrix depends on the set alone)
    nf = 0
    for j in range(n):
        if wset[j] == 0:
            idx[nf] = j
            nf += 1
    for it in range(max_iter):
        # r = nu - B_W x_W - B_F p_F
        for a in range(m):
            r[a] = r0[a]
        for j in range(n):
            if wset[j] != 0:
                dx = x[j] - p[j]
                for a in range(m):
                    r[a] -= B[a, j] * dx
        # s <- V (B ub - nu) at the subproblem's solution (for the multipliers)
        if nf > m:
            for a in range(m):
                for b in range(a + 1):
                    acc = ev[a] if a == b else 0.0
                    for j in range(n):
                        acc += F[a, j] * B[b, j]
                    T[a, b] = acc
                t[a] = T[a, a]
            kap = _spd_factor(m, T, m, t)
            if not 0.0 < kap <= KAPPA_MAX:
                return NEED_QR, it
            _spd_solve(m, T, m, r, w, y)
            if kap > KAPPA_REFINE:
                # one refinement step on the augmented system: t = r - eps V^-1 y - B_F d
                for a in range(m):
                    t[a] = r[a] - ev[a] * y[a]
                for j in range(n):
                    acc = 0.0
                    for a in range(m):
                        acc += F[a, j] * y[a]
                    for a in range(m):
                        t[a] -= B[a, j] * acc
                _spd_solve(m, T, m, t, w, s)
                for a in range(m):
                    y[a] += s[a]
            for a in range(m):
                s[a] = -eps * y[a]
            for j in range(n):  # the fixed inputs' entries are not read
                acc = p[j]
                for a in range(m):
                    acc += Bs[a, j] * y[a]
                ub[j] = acc
        elif nf > 0:
            for a in range(nf):
                ja = idx[a]
                for b in range(a + 1):
                    jb = idx[b]
                    acc = ew[ja] if a == b else 0.0
                    for i in range(m):
                        acc += Bs[m + i, ja] * B[i, jb]
                    T[a, b] = acc
                t[a] = T[a, a]
                acc = 0.0
                for i in range(m):
                    acc += Bs[m + i, ja] * r[i]
                s[a] = acc
            kap = _factor_small(nf, T, t)
            if not 0.0 < kap <= KAPPA_MAX:
                return NEED_QR, it
            _solve_small(nf, T, s, w, y)
            for i in range(m):  # s = r - B_F d
                acc = r[i]
                for a in range(nf):
                    acc -= B[i, idx[a]] * y[a]
                s[i] = acc
            if kap > KAPPA_REFINE:
                # one refinement step: t = B_F^T V (r - B_F d) - eps W_F^2 d
                for a in range(nf):
                    ja = idx[a]
                    acc = -ew[ja] * y[a]
                    for i in range(m):
                        acc += Bs[m + i, ja] * s[i]
                    t[a] = acc
                _solve_small(nf, T, t, w, s)
                for a in range(nf):
                    y[a] += s[a]
                for i in range(m):
                    acc = r[i]
                    for a in range(nf):
                        acc -= B[i, idx[a]] * y[a]
                    s[i] = acc
            for a in range(nf):
                ub[idx[a]] = p[idx[a]] + y[a]
            for i in range(m):
                s[i] = -s[i] * (wv[i] * wv[i])
        else:
            for i in range(m):
                s[i] = -r[i] * (wv[i] * wv[i])
        # largest feasible step from x towards ub
        alpha = 1.0
        block = -1
        qb = -1
        for q in range(nf):
            j = idx[q]
            u = ub[j]
            if u < lo[j]:
                a = (lo[j] - x[j]) / (u - x[j])
                if a < alpha:
                    alpha = a
                    block = j
                    qb = q
            elif u > hi[j]:
                a = (hi[j] - x[j]) / (u - x[j])
                if a < alpha:
                    alpha = a
                    block = j
                    qb = q
        if block >= 0:
            for q in range(nf):
                j = idx[q]
                x[j] += alpha * (ub[j] - x[j])
            join_bound(block, ub, lo, hi, wset, x)
            for a in range(m):
                F[a, block] = 0.0
            nf -= 1
            for q in range(qb, nf):
                idx[q] = idx[q + 1]
            continue
        for q in range(nf):
            j = idx[q]
            x[j] = ub[j]
        # multipliers of the working set: g = B^T V (B x - nu) + eps W_u^2 (x - p)
        worst = 0.0
        jw = -1
        nax = -1.0
        nb = 0.0
        for j in range(n):
            if wset[j] == 0 or lo[j] == hi[j]:
                continue
            g = ew[j] * (x[j] - p[j])
            for i in range(m):
                g += B[i, j] * s[i]
            lam = g if wset[j] == -1 else -g  # >= 0 at the optimum
            if lam < worst:
                if nax < 0.0:  # |A x| and |b| of the least-squares form, once
                    nax = 0.0
                    for i in range(m):
                        v = wv[i] * wv[i]
                        bx = nu[i] + s[i] / v
                        nax += v * bx * bx
                        nb += v * nu[i] * nu[i]
                    for k in range(n):
                        nax += ew[k] * x[k] * x[k]
                        nb += ew[k] * p[k] * p[k]
                    nax = math.sqrt(nax)
                    nb = math.sqrt(nb)
                cn = ew[j]
                for i in range(m):
                    cn += Bs[m + i, j] * B[i, j]
                if lam < -REL * math.sqrt(cn) * (nax + nb):
                    worst = lam
                    jw = j
        if jw < 0:
            return CONVERGED, it + 1
        wset[jw] = 0
        for a in range(m):
            F[a, jw] = Bs[a, jw]
        q = nf
        while q > 0 and idx[q - 1] > jw:
            idx[q] = idx[q - 1]
            q -= 1
        idx[q] = jw
        nf += 1
    return STOPPED, max_iter


@inlined
def gram_solve(m, n, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx):
    """:func:`gram_core`, with (m, n) as compile-time constants for the mixer shapes of
    issue 20 (4 x 6 hexacopter, 6 x 8 tilt-rotor quadrotor, 6 x 12 omnidirectional
    hexacopter): numba compiles one version per constant pair, in which LLVM unrolls the
    short loops (measured ~1.4x faster than run-time sizes on 4 x 6).  Every other shape
    runs the run-time-sized version.  Each extra version costs ~10 s of first compilation
    (then cached), hence only these."""
    if m == 4 and n == 6:
        return gram_core(4, 6, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx)
    if m == 6 and n == 8:
        return gram_core(6, 8, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx)
    if m == 6 and n == 12:
        return gram_core(6, 12, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx)
    return gram_core(m, n, B, nu, wv, wu, eps, p, lo, hi, x, wset, max_iter, Bs, T, gv, idx)
