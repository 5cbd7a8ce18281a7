"""Compiled allocation kernels for any m x n problem (m <= 8 objectives, n <= 16 inputs).

The problem form is the planar one (:mod:`.kernel`, design section 6),

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi,

written as the least-squares problem ``min ||A u - b||`` with ``A = [W_v B; sqrt(eps) W_u]``
(``(m + n) x n``) and ``b = [W_v nu; sqrt(eps) W_u u_p]``.  The planar loops keep their
fixed-size 2-row kernels (:mod:`.kernel`); these are the general path, used by
:func:`tiltalloc.allocate`, :func:`tiltalloc.allocate_many` and by every built-in
:class:`~.base.Allocator` on a problem that is not 2 x 2 or 2 x 3.

Workspaces are sized from (m, n) by :func:`workspace`; the kernels allocate nothing (no
``np.linalg``: the small dense linear algebra is written out here).

* ``pinv``, ``wpinv``, ``nullspace``: the (weighted) minimum-norm least-squares solution
  ``u = u_p + W_u^-1 (B W_u^-1)^+ (nu - B u_p)`` (:mod:`.minnorm`): by a column-pivoted
  Householder QR of ``(B W_u^-1)^T`` where its R proves full row rank at ``rank_tol`` (the
  Faddeev-Kublanovskaya bound), else from a one-sided Jacobi SVD of ``B W_u^-1`` (rows
  orthogonalised by plane rotations until every pair is orthogonal to 1e-15 relative).  Rank:
  singular values ``sigma_i <= rank_tol * sigma_max`` are dropped
  (``rank_tol`` = :data:`RANK_TOL` = 1e-10 by default, relative to ``sigma_max``, never an
  absolute or determinant test); the status is ``SINGULAR`` when the rank is below m
  (``u`` is still the truncated minimum-norm least-squares solution) or B is zero.  1e-10
  sits far below the 1/cond ~ 5e-7 of the raw tilt-rotor Jacobian at hover and far above
  the ~1e-15 rounding level of an exactly rank-deficient B.  Bounds are not used.
* ``qp`` (and ``gait``, whose pinned inputs arrive as ``lo = hi``): Härkegård's primal
  active-set method (QCAT ``wls_alloc``).  Two ways of solving each working-set
  subproblem, the first tried first:

  - fast path (:mod:`.pushthrough`): a tiny SPD system, never larger than m x m -- the
    push-through form ``(B_F W_F^-2 B_F^T + eps W_v^-2) y = r`` when more inputs are free
    than there are objectives, else the ``n_F x n_F`` normal equations -- formed afresh
    for the working set, factorised by a hand-written ``L D L^T``; where the condition
    bound from the factor exceeds :data:`.pushthrough.KAPPA_REFINE` = 1e3, one step of
    iterative refinement whose residual comes from B, the weights and eps (not from the
    formed matrix), so the result is that of a QR solve while ``kappa u`` is small (below
    1e3 a single solve is already within ~1e-12 and the working sets are the same).
    ``(m, n)`` are compile-time constants for 4 x 6, 6 x 8 and 6 x 12.
  - QR path (here), taken over from the same feasible point and working set when the
    fast path's condition bound from its factor, ``m sum_i G_ii (G^-1)_ii``, exceeds
    :data:`.pushthrough.KAPPA_MAX` = 1e8 (or a pivot is not positive): a QR factorisation
    of ``A_F`` (the free columns), kept as ``T = Q^T [A b]`` and brought up to date by
    Givens rotations as columns leave (a bound becomes active) or join (a bound is
    released); the cold factorisation folds the m dense rows into the ``sqrt(eps) W_u``
    rows (R already) by one Householder reflection per column.  No normal equations, so
    its accuracy follows cond(A), not cond(A)^2.

  Warm start: a working
  set (``-1`` at lo, ``0`` free, ``+1`` at hi) and a starting point ``u0``.  A multiplier
  counts as negative below ``-1e-13 |a_j| (|A u| + |b|)`` (its rounding level).
* ``rpi``: the redistributed pseudo-inverse on the same factorisation (violators fixed at
  their bound, never released).

Status codes are those of :class:`~tiltalloc.alloc.status.Status` (``kernel.OK`` ...).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from .kernel import AT_BOUND, FALLBACK, GAIT, NONFINITE, NULLSPACE, OK, PINV, QP, RPI, SINGULAR
from .minnorm import jacobi_min_norm as _pinv_solve
from .minnorm import qr_min_norm as _pinv_qr
from .pushthrough import N_GRAM_VEC, NEED_QR, gram_solve, join_bound

__all__ = ["MAX_M", "MAX_N", "RANK_TOL", "MAX_ITER", "workspace", "solve_many", "solve_single",
           "solve_ls_many", "inputs_ok"]

MAX_M = 8
MAX_N = 16
RANK_TOL = 1e-10
"""Default relative rank tolerance: ``sigma_i > RANK_TOL * sigma_max`` counts."""
MAX_ITER = 100
"""Default active-set iteration cap (Härkegård's ``imax``)."""

# rows of the vector workspace (each of length m + n)
V_B, V_C, V_UB, V_LO, V_HI, V_RES, V_P = range(7)
N_VEC = 7
_REL = 1e-13       # multiplier sign tolerance, relative (see the module docstring)


def workspace(m: int, n: int) -> tuple[np.ndarray, ...]:
    """The work arrays of one (m, n) problem: ``A`` ((m+n) x n, at least 3m rows: the
    scaled copies of B of :func:`.pushthrough.gram_core`), ``T`` ((m+n) x (n+1), at
    least square: the Jacobi rotations of the pinv family), the row bookkeeping of the
    factorisation ((2, m+n) int), the vectors ((7 + 10, m+n): this module's, then those of
    :func:`.pushthrough.gram_core`) and the column order (n)."""
    M = m + n
    return (np.zeros((max(M, 3 * m), n)), np.zeros((M, max(M, n + 1, 2 * m))),
            np.zeros((2, M), dtype=np.int64),
            np.zeros((N_VEC + N_GRAM_VEC, M)), np.zeros(n, dtype=np.int64))


# --- the factorisation of the free columns --------------------------------------------------
#
# T = Q^T [A b] is kept whole (every column, the fixed ones and b too), never Q: the rows
# ir[0, :nf] of T, read in the columns perm[:nf], are the upper-triangular R of A_F = Q R;
# the other rows ("rest", ir[1, row] == 0) are zero in every free column.  Bringing a column
# in combines the rest rows that are non-zero in it into one new R row; taking one out
# re-triangularises the rows below it.  Plane rotations only, so the accuracy is that of a
# QR of A_F (it follows cond(A), not cond(A)^2).

@inlined
def _rot(a, b):
    """(c, s, r) with [c s; -s c] [a; b] = [r; 0]."""
    r = math.sqrt(a * a + b * b)  # no overflow at these scales; hypot costs ~20 ns more
    if r == 0.0:
        return 1.0, 0.0, 0.0
    return a / r, b / r, r


@inlined
def _rotate_rows(T, perm, t0, n, r1, r2, c, s):
    """Rows (r1, r2) of T <- [c s; -s c] (r1, r2), over the columns perm[t0:] and b (the
    others are zero in both rows)."""
    for t in range(t0, n + 1):
        k = perm[t] if t < n else n
        t1 = T[r1, k]
        t2 = T[r2, k]
        T[r1, k] = c * t1 + s * t2
        T[r2, k] = -s * t1 + c * t2


@hot
def _fact_insert(M, n, T, ir, perm, nf, j):
    """Bring column j into the factorisation (nf free columns); returns nf + 1.

    ``perm`` is a permutation of the columns: the free ones in factorisation order, then the
    fixed ones."""
    for t in range(nf, n):
        if perm[t] == j:
            perm[t] = perm[nf]
            perm[nf] = j
            break
    top = -1
    for r in range(M):
        if ir[1, r] != 0 or T[r, j] == 0.0:
            continue
        if top < 0:
            top = r
            continue
        c, s, rr = _rot(T[top, j], T[r, j])
        _rotate_rows(T, perm, nf + 1, n, top, r, c, s)
        T[top, j] = rr
        T[r, j] = 0.0
    if top < 0:  # column j is zero on the rest: take any rest row (A lacks rank; guarded)
        for r in range(M):
            if ir[1, r] == 0:
                top = r
                break
    ir[0, nf] = top
    ir[1, top] = 1
    return nf + 1


@hot
def _fact_delete(n, T, ir, perm, nf, p):
    """Take the p-th free column (factorisation order) out; returns nf - 1."""
    j = perm[p]
    for q in range(p, nf - 1):
        perm[q] = perm[q + 1]
    perm[nf - 1] = j
    for q in range(p, nf - 1):
        k = perm[q]
        r1 = ir[0, q]
        r2 = ir[0, q + 1]
        b = T[r2, k]
        if b != 0.0:
            c, s, rr = _rot(T[r1, k], b)
            _rotate_rows(T, perm, q + 1, n, r1, r2, c, s)
            T[r1, k] = rr
            T[r2, k] = 0.0
    ir[1, ir[0, nf - 1]] = 0
    return nf - 1


@hot
def _fact_remove_input(n, T, ir, perm, nf, j):
    for p in range(nf):
        if perm[p] == j:
            return _fact_delete(n, T, ir, perm, nf, p)
    return nf


@hot
def _factor(M, md, n, A, b, wset, T, ir, perm):
    """T = [A b] triangularised on the free columns; returns nf.

    With a diagonal tail (``md < M``: rows md + j hold A[md + j, j], the problem form's
    sqrt(eps) W_u), the free columns' tail rows are R already, and the md dense rows are
    folded into it by one Householder reflection per column (on m + 1 rows): about
    2 (m + 1) n^2 / 2 operations instead of a full QR."""
    for r in range(M):
        for k in range(n):
            T[r, k] = A[r, k]
        T[r, n] = b[r]
        ir[1, r] = 0
    nf = 0
    for j in range(n):
        if wset[j] == 0:
            perm[nf] = j
            nf += 1
    t = nf
    for j in range(n):
        if wset[j] != 0:
            perm[t] = j
            t += 1
    if md < M:
        # one Householder reflection per free column, on its tail row and the md dense rows
        for q in range(nf):
            k = perm[q]
            r1 = md + k
            ir[0, q] = r1
            ir[1, r1] = 1
            x0 = T[r1, k]
            ss = 0.0
            for i in range(md):
                ss += T[i, k] * T[i, k]
            if ss == 0.0:
                continue
            nx = math.sqrt(x0 * x0 + ss)
            alpha = -nx if x0 >= 0.0 else nx
            v0 = x0 - alpha                        # v = (v0, T[0:md, k])
            beta = 1.0 / (nx * (nx + abs(x0)))     # 2 / (v^T v)
            for t in range(q + 1, n + 1):
                c = perm[t] if t < n else n
                w = v0 * T[r1, c]
                for i in range(md):
                    w += T[i, k] * T[i, c]
                w *= beta
                T[r1, c] -= w * v0
                for i in range(md):
                    T[i, c] -= w * T[i, k]
            T[r1, k] = alpha
            for i in range(md):
                T[i, k] = 0.0
        return nf
    nfree = nf
    nf = 0
    for q in range(nfree):
        nf = _fact_insert(M, n, T, ir, perm, nf, perm[q])
    return nf


@hot
def _fact_solve(n, T, ir, perm, nf, x, c, ub):
    """ub[F] = argmin ||A_F z - (b - A_W x_W)|| from the factorisation."""
    for q in range(nf):
        r = ir[0, q]
        s = T[r, n]
        for t in range(nf, n):
            s -= T[r, perm[t]] * x[perm[t]]
        c[q] = s
    for q in range(nf - 1, -1, -1):
        r = ir[0, q]
        s = c[q]
        for k in range(q + 1, nf):
            s -= T[r, perm[k]] * c[k]
        c[q] = s / T[r, perm[q]]
    for q in range(nf):
        ub[perm[q]] = c[q]


@hot
def _residual(M, md, n, A, b, x, res):
    """res = A x - b; returns |A x|."""
    nax = 0.0
    for k in range(md):
        s = 0.0
        for j in range(n):
            s += A[k, j] * x[j]
        nax += s * s
        res[k] = s - b[k]
    if md < M:
        for j in range(n):
            s = A[md + j, j] * x[j]
            nax += s * s
            res[md + j] = s - b[md + j]
    return math.sqrt(nax)


@inlined
def _column_dot(M, md, A, j, v):
    s = 0.0
    for k in range(md):
        s += A[k, j] * v[k]
    if md < M:
        s += A[md + j, j] * v[md + j]
    return s


# --- the active-set solver on min ||A u - b||, lo <= u <= hi ---------------------------------

@hot
def bvls_core(M, md, n, A, b, lo, hi, x, wset, max_iter, T, ir, perm, vec):
    """Härkegård's active-set iteration from the feasible ``x`` and working set ``wset``
    (``lo[j] == hi[j]`` is a pinned input: in the set, never released).  ``A`` must have
    full column rank on every free set (true for the problem form with eps > 0, w_u > 0);
    rows ``md..M-1`` are its diagonal block when ``md < M`` (see :func:`_factor`).
    Returns ``(converged, iterations)``; ``x`` and ``wset`` hold the result."""
    c = vec[V_C]
    ub = vec[V_UB]
    res = vec[V_RES]
    nb = 0.0
    for k in range(M):
        nb += b[k] * b[k]
    nb = math.sqrt(nb)
    nf = _factor(M, md, n, A, b, wset, T, ir, perm)
    for it in range(max_iter):
        for j in range(n):
            ub[j] = x[j]
        if nf > 0:
            _fact_solve(n, T, ir, perm, nf, x, c, ub)
        # largest feasible step from x towards ub
        alpha = 1.0
        block = -1
        for j in range(n):
            if wset[j] != 0:
                continue
            d = ub[j] - x[j]
            if ub[j] < lo[j] and d < 0.0:
                a = (lo[j] - x[j]) / d
                if a < alpha:
                    alpha = a
                    block = j
            elif ub[j] > hi[j] and d > 0.0:
                a = (hi[j] - x[j]) / d
                if a < alpha:
                    alpha = a
                    block = j
        if block >= 0:
            for j in range(n):
                if wset[j] == 0:
                    x[j] += alpha * (ub[j] - x[j])
            join_bound(block, ub, lo, hi, wset, x)
            nf = _fact_remove_input(n, T, ir, perm, nf, block)
            continue
        for j in range(n):
            x[j] = ub[j]
        # multipliers of the working set: release the most negative one
        nax = _residual(M, md, n, A, b, x, res)
        worst = 0.0
        jw = -1
        for j in range(n):
            if wset[j] == 0 or lo[j] == hi[j]:
                continue
            g = _column_dot(M, md, A, j, res)
            lam = g if wset[j] == -1 else -g  # >= 0 at the optimum
            if lam < worst:
                cn = math.sqrt(_column_dot(M, md, A, j, A[:, j]))
                if lam < -_REL * cn * (nax + nb):
                    worst = lam
                    jw = j
        if jw < 0:
            return True, it + 1
        wset[jw] = 0
        nf = _fact_insert(M, n, T, ir, perm, nf, jw)
    return False, max_iter


@hot
def _rpi_core(M, md, n, A, b, lo, hi, x, wset, T, ir, perm, vec):
    """Redistributed pseudo-inverse on min ||A u - b||; returns (any fixed, rounds)."""
    c = vec[V_C]
    ub = vec[V_UB]
    for j in range(n):
        wset[j] = 0
        if lo[j] == hi[j]:
            wset[j] = -1
            x[j] = lo[j]
    nf = _factor(M, md, n, A, b, wset, T, ir, perm)
    fixed = False
    rounds = 0
    for _ in range(n + 1):
        rounds += 1
        for j in range(n):
            ub[j] = x[j]
        if nf > 0:
            _fact_solve(n, T, ir, perm, nf, x, c, ub)
        more = False
        for j in range(n):
            if wset[j] == 0 and ub[j] < lo[j]:
                wset[j] = -1
                x[j] = lo[j]
                nf = _fact_remove_input(n, T, ir, perm, nf, j)
                more = True
            elif wset[j] == 0 and ub[j] > hi[j]:
                wset[j] = 1
                x[j] = hi[j]
                nf = _fact_remove_input(n, T, ir, perm, nf, j)
                more = True
        if not more:
            break
        fixed = True
    for j in range(n):
        if wset[j] == 0:
            x[j] = min(max(ub[j], lo[j]), hi[j])
    return fixed, rounds


# --- one problem of the form, any method -------------------------------------------------------

@inlined
def _sanitise(n, lo_in, hi_in, lo, hi):
    """The planar kernel's rule: a NaN bound is no bound, an empty interval the point at
    its midpoint (its finite end); returns True when that happened."""
    bad = False
    for j in range(n):
        a = lo_in[j]
        b = hi_in[j]
        if a != a:
            a = -np.inf
            bad = True
        if b != b:
            b = np.inf
            bad = True
        if a > b:
            mid = 0.5 * (a + b)
            if not math.isfinite(mid):
                mid = a if math.isfinite(a) else b
            a = mid
            b = mid
            bad = True
        lo[j] = a
        hi[j] = b
    return bad


@inlined
def _lsq_form(m, n, B, nu, wu, wv, eps, p, A, b):
    """A = [W_v B; sqrt(eps) W_u], b = [W_v nu; sqrt(eps) W_u p]."""
    se = math.sqrt(eps)
    for i in range(m):
        for j in range(n):
            A[i, j] = wv[i] * B[i, j]
        b[i] = wv[i] * nu[i]
    for k in range(n):
        for j in range(n):
            A[m + k, j] = se * wu[j] if j == k else 0.0
        b[m + k] = se * wu[k] * p[k]


@inlined
def min_norm_full_rank(method, m, n, B, nu, wu, up, pref, rank_tol, T, vec, perm, u):
    """``pinv``, ``wpinv``, ``nullspace`` (``pref``: u_p = up) of a B the pivoted QR proves of
    full row rank: u = u_p + W^-1 (B W^-1)^+ (nu - B u_p) in u[:n], True; False (u not set)
    when B is not proved of full rank or an input is not finite -- then :func:`solve_one`
    decides.  Small enough for a loop's stage to inline (the 3-D loop does)."""
    r = vec[V_B]
    for i in range(m):
        s = nu[i]
        for j in range(n):
            b = B[i, j]
            if pref:
                s -= b * up[j]
            if not math.isfinite(b):
                return False
        if not math.isfinite(s):
            return False
        r[i] = s
    if not _pinv_qr(m, n, B, r, wu, method != PINV, rank_tol, T, vec[V_RES], vec[V_C], perm,
                    u):
        return False
    if pref:
        for j in range(n):
            u[j] += up[j]
    return True


@inlined
def solve_one(method, m, n, B, nu, lo_in, hi_in, wu, wv, eps, up, use_pref, u0, have_u0,
              wset, rank_tol, max_iter, A, T, ir, vec, perm, u):
    """Solve one m x n problem with ``method`` (a :mod:`.kernel` id); fill u[:n] and the
    working set ``wset`` (in: the warm start, qp/gait only); return (status, iterations)."""
    M = m + n
    pref = use_pref or method == NULLSPACE
    finite = True
    for i in range(m):
        if not math.isfinite(nu[i]):
            finite = False
        for j in range(n):
            if not math.isfinite(B[i, j]):
                finite = False
    for j in range(n):
        if pref and not math.isfinite(up[j]):
            finite = False
        if have_u0 and not math.isfinite(u0[j]):
            finite = False
    if not finite:
        for j in range(n):
            u[j] = min(max(0.0, lo_in[j]), hi_in[j]) if lo_in[j] <= hi_in[j] else 0.0
            wset[j] = 0
        return NONFINITE, 0
    p = vec[V_P]
    for j in range(n):
        p[j] = up[j] if pref else 0.0
    if method == PINV or method == 1 or method == NULLSPACE:  # 1: WPINV
        if min_norm_full_rank(method, m, n, B, nu, wu, up, pref, rank_tol, T, vec, perm, u):
            for j in range(n):
                wset[j] = 0
            return OK, 0  # full rank, proved by the factor: no SVD needed
        r = vec[V_B]
        for i in range(m):
            s = nu[i]
            if pref:
                for j in range(n):
                    s -= B[i, j] * p[j]
            r[i] = s
        rank, sweeps = _pinv_solve(m, n, B, r, wu, method != PINV, rank_tol, A, T,
                                   vec[V_RES], u)
        for j in range(n):
            u[j] += p[j]
            wset[j] = 0
        return (OK if rank == m else SINGULAR), sweeps
    if method != QP and method != GAIT and method != RPI:
        return SINGULAR, 0  # unknown method id: refuse rather than guess
    lo = vec[V_LO]
    hi = vec[V_HI]
    bad = _sanitise(n, lo_in, hi_in, lo, hi)
    if method == RPI:
        b = vec[V_B]
        _lsq_form(m, n, B, nu, wu, wv, eps, p, A, b)
        fixed, rounds = _rpi_core(M, m, n, A, b, lo, hi, u, wset, T, ir, perm, vec)
        if bad:
            return FALLBACK, rounds
        return (AT_BOUND if fixed else OK), rounds
    # feasible start consistent with the working set
    for j in range(n):
        if lo[j] == hi[j]:
            wset[j] = -1
        elif wset[j] < 0 and not math.isfinite(lo[j]):
            wset[j] = 0
        elif wset[j] > 0 and not math.isfinite(hi[j]):
            wset[j] = 0
        elif wset[j] < -1 or wset[j] > 1:
            wset[j] = 0
        if wset[j] == -1:
            u[j] = lo[j]
        elif wset[j] == 1:
            u[j] = hi[j]
        else:
            x0 = u0[j] if have_u0 else p[j]
            u[j] = min(max(x0, lo[j]), hi[j])
    code, iters = gram_solve(m, n, B, nu, wv, wu, eps, p, lo, hi, u, wset, max_iter, A, T,
                             vec[N_VEC:], perm)
    done = code > 0
    if code == NEED_QR:  # too ill-conditioned for the small SPD system: QR from here on
        b = vec[V_B]
        _lsq_form(m, n, B, nu, wu, wv, eps, p, A, b)
        done, more = bvls_core(M, m, n, A, b, lo, hi, u, wset, max_iter - iters, T, ir, perm,
                               vec)
        iters += more
    if not done or bad:
        return FALLBACK, iters
    for j in range(n):
        if wset[j] != 0 and lo[j] != hi[j]:  # a pinned input is no active bound
            return AT_BOUND, iters
    return OK, iters


@hot
def solve_single(method, m, n, B, nu, lo_in, hi_in, wu, wv, eps, up, use_pref, u0, have_u0,
                 wset, rank_tol, max_iter, A, T, ir, vec, perm, u):
    """:func:`solve_one` as a compiled function of its own: a caller's kernel (the 3-D loop's
    stage) calls it instead of inlining the whole solver, which kept its compile to minutes;
    returns the status."""
    st, _ = solve_one(method, m, n, B, nu, lo_in, hi_in, wu, wv, eps, up, use_pref, u0, have_u0,
                      wset, rank_tol, max_iter, A, T, ir, vec, perm, u)
    return st


@inlined
def _row(X, i):
    """Row i of a stacked array, or its only row when shared (leading axis 1)."""
    return X[i if X.shape[0] > 1 else 0]


@hot
def solve_many(method, m, n, B, nu, lo, hi, wu, wv, eps, up, use_pref, u0, have_u0, wset_in,
               rank_tol, max_iter, A, T, ir, vec, perm, U, status, iters, wset_out):
    """:func:`solve_one` over N problems in one compiled loop.  Every input has a leading
    problem axis of length N (stacked) or 1 (shared); U, status, iters, wset_out have N."""
    N = U.shape[0]
    for i in range(N):
        ws = wset_out[i]
        w0 = _row(wset_in, i)
        for j in range(n):
            ws[j] = w0[j]
        st, it = solve_one(method, m, n, _row(B, i), _row(nu, i), _row(lo, i), _row(hi, i),
                           _row(wu, i), _row(wv, i), eps[i if eps.shape[0] > 1 else 0],
                           _row(up, i), use_pref, _row(u0, i), have_u0, ws, rank_tol,
                           max_iter, A, T, ir, vec, perm, U[i])
        status[i] = st
        iters[i] = it


@hot
def solve_ls_many(Ast, bst, lo, hi, x0, max_iter, T, ir, vec, perm, U, status, iters, wset_out):
    """min ||A_i z - b_i||, lo <= z <= hi over N stacked (or shared) problems from a cold
    start at clip(x0) (the reduced problems of ``gait``'s matrix pins)."""
    N = U.shape[0]
    M = Ast.shape[1]
    n = Ast.shape[2]
    for i in range(N):
        li = _row(lo, i)
        hi_ = _row(hi, i)
        xi = _row(x0, i)
        x = U[i]
        ws = wset_out[i]
        for j in range(n):
            ws[j] = 0
            if li[j] == hi_[j]:
                ws[j] = -1
            x[j] = min(max(xi[j], li[j]), hi_[j])
        done, it = bvls_core(M, M, n, _row(Ast, i), _row(bst, i), li, hi_, x, ws, max_iter,
                             T, ir, perm, vec)
        at = False
        for j in range(n):
            if ws[j] != 0 and li[j] != hi_[j]:
                at = True
        status[i] = FALLBACK if not done else (AT_BOUND if at else OK)
        iters[i] = it


@inlined
def _all_positive(x):
    ok = True
    for k in range(x.size):  # no early exit, so that LLVM vectorises it
        ok &= 0.0 < x[k] < np.inf
    return ok


@hot
def inputs_ok(lo, hi, wu, wv, eps):
    """True when no bound is NaN, ``lo <= hi`` and every weight and eps is finite and > 0,
    over stacked or shared (leading axis 1) C-contiguous rows: the value checks of the
    standalone API in one compiled pass (numpy's cost a fixed ~30 us more); the caller finds
    and names the problem only when this is False."""
    ok = True
    if lo.shape[0] == hi.shape[0]:
        lf = lo.reshape(lo.size)
        hf = hi.reshape(hi.size)
        for k in range(lf.size):
            ok &= lf[k] <= hf[k]  # False for NaN too
    else:
        n = lo.shape[1]
        for i in range(max(lo.shape[0], hi.shape[0])):
            li = _row(lo, i)
            hi_ = _row(hi, i)
            for j in range(n):
                ok &= li[j] <= hi_[j]
    return (ok and _all_positive(wu.reshape(wu.size)) and _all_positive(wv.reshape(wv.size))
            and _all_positive(eps))
