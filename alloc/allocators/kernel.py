"""Compiled allocation kernels: one problem form, a method chosen by an integer id.

Every kernel solves (a special case of) QCAT's weighted least squares

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi

for a 2 x n effectiveness B (n = 2 or 3).  ``u_p`` is the loop's split-holding preference
when the method honours it, zero otherwise.  The kernels write into preallocated arrays and
return a status code, so that the simulator's hot path allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from ..status import Status

# method ids (the registry maps names to these)
PINV, WPINV, NULLSPACE, RPI, QP, GAIT = 0, 1, 2, 3, 4, 5

# status codes as plain integers (numba reads module constants), from the one enum
OK, AT_BOUND, FALLBACK = int(Status.OK), int(Status.AT_BOUND), int(Status.FALLBACK)
SINGULAR, NONFINITE = int(Status.SINGULAR), int(Status.NONFINITE)
STATUS_NAMES = tuple(s.label for s in Status)

# layout of the allocator parameter vector AP
A_EPS = 0          # eps of the problem form (qp)
A_WU = 1           # W_u diagonal, 3 entries (1, 2, 3)
A_WV = 4           # W_v diagonal, 2 entries (4, 5)
A_PREF = 6         # 1.0: use the loop's u_pref, 0.0: u_p = 0
A_SING_TOL = 7     # det(B B^T) / tr^2 below which B counts as singular (sigma ratio ~1e-6)
A_MAX_ITER = 8     # active-set iteration cap
N_APARAMS = 9

# integer workspace: the qp working set (0 free, -1 at lo, +1 at hi) per input
IW_SET = 0
N_IWORK = 4

# float workspace offsets (ws has 64 entries)
W_UPREV = 8        # previous solution, warm start of qp (3)
W_HAVE_PREV = 11   # 1.0 once W_UPREV holds a solution
W_UBAR = 12        # equality-constrained minimiser on the current working set (3)
W_U = 16           # current feasible iterate (3)
W_LO = 20          # sanitised bounds (3)
W_HI = 24          # (3)
W_GLO = 28         # gait scheduling: bounds with the tilt input pinned (3)
W_GHI = 32         # (3)


@inlined
def _finite2(nu):
    return math.isfinite(nu[0]) and math.isfinite(nu[1])


@inlined
def effectiveness_singular(n, B, tol):
    """True when the effectiveness is zero (every entry of B, e.g. both propellers
    stopped): no input moves the output, whatever the method.  The simulator checks it
    for every method before allocating (the run stops as singular); a rank-deficient but
    non-zero B is left to the method (pinv calls it singular, the regularised qp and rpi
    solve it in the least-squares sense)."""
    for j in range(n):
        if B[0, j] != 0.0 or B[1, j] != 0.0:
            return False
    return True


@inlined
def weighted_pinv(n, B, nu, AP, weighted, up, use_pref, tol, u):
    """u = u_p + W^-2 B^T (B W^-2 B^T)^-1 (nu - B u_p); returns OK or SINGULAR.

    With W = I and u_p = 0 this is the paper's pinv (eq. 12); with u_p it is pinv plus the
    null-space term (I - B^+ B) u_p.  Weights are read from AP when ``weighted``.

    Singular when ``det(G) <= tol tr(G)^2`` for G = B W^-2 B^T (tol = ``A_SING_TOL``,
    1e-12): for two rows this is the closed form of a relative singular-value test, since
    with G's eigenvalues sigma_1^2 >= sigma_2^2 and r = (sigma_2 / sigma_1)^2,
    det / tr^2 = r / (1 + r)^2 ~ r, i.e. singular when sigma_min / sigma_max < ~1e-6.  The
    general m x n kernels (:mod:`.general`) test sigma_min / sigma_max from an SVD instead.
    """
    r0 = nu[0]
    r1 = nu[1]
    if use_pref:
        for j in range(n):
            r0 -= B[0, j] * up[j]
            r1 -= B[1, j] * up[j]
    g00 = 0.0
    g01 = 0.0
    g11 = 0.0
    for j in range(n):
        iw = 1.0
        if weighted:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
        g00 += B[0, j] * B[0, j] * iw
        g01 += B[0, j] * B[1, j] * iw
        g11 += B[1, j] * B[1, j] * iw
    det = g00 * g11 - g01 * g01
    tr = g00 + g11
    if not (det > tol * tr * tr) or not math.isfinite(det):
        for j in range(n):
            u[j] = 0.0
        return SINGULAR
    y0 = (g11 * r0 - g01 * r1) / det
    y1 = (g00 * r1 - g01 * r0) / det
    for j in range(n):
        iw = 1.0
        if weighted:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
        u[j] = (B[0, j] * y0 + B[1, j] * y1) * iw
        if use_pref:
            u[j] += up[j]
    return OK


@inlined
def gait_schedule(B, nu, tol, u):
    """The gait loop's square 2 x 2 inverse (its tilt is scheduled already)."""
    det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
    scale = B[0, 0] * B[0, 0] + B[1, 0] * B[1, 0] + B[0, 1] * B[0, 1] + B[1, 1] * B[1, 1]
    if not (abs(det) > math.sqrt(tol) * scale):
        return SINGULAR
    u[0] = (B[1, 1] * nu[0] - B[0, 1] * nu[1]) / det
    u[1] = (B[0, 0] * nu[1] - B[1, 0] * nu[0]) / det
    return OK


@hot
def _eqp(n, B, nu, AP, p, fixed, vals, out):
    """Minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - p)||^2 over the free u (fixed[j] == 0),
    the others held at vals[j]; write the whole u into out.

    Two or more free inputs: the 2 x 2 "push-through" form
    u_F = p_F + W_F^-2 B_F^T (B_F W_F^-2 B_F^T + eps W_v^-2)^-1 (r - B_F p_F), which is
    well conditioned whenever B_F has full row rank, and symmetric positive definite for any
    B_F since eps > 0.  One free input: the scalar normal equation.
    """
    eps = AP[A_EPS]
    r0 = nu[0]
    r1 = nu[1]
    nf = 0
    jf = 0
    for j in range(n):
        if fixed[j] != 0:
            out[j] = vals[j]
            r0 -= B[0, j] * vals[j]
            r1 -= B[1, j] * vals[j]
        else:
            nf += 1
            jf = j
    if nf == 0:
        return
    v0 = AP[A_WV] * AP[A_WV]
    v1 = AP[A_WV + 1] * AP[A_WV + 1]
    if nf == 1:
        w2 = AP[A_WU + jf] * AP[A_WU + jf]
        b0 = B[0, jf]
        b1 = B[1, jf]
        num = b0 * v0 * r0 + b1 * v1 * r1 + eps * w2 * p[jf]
        den = b0 * v0 * b0 + b1 * v1 * b1 + eps * w2
        out[jf] = num / den
        return
    g00 = eps / v0
    g11 = eps / v1
    g01 = 0.0
    for j in range(n):
        if fixed[j] == 0:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
            r0 -= B[0, j] * p[j]
            r1 -= B[1, j] * p[j]
            g00 += B[0, j] * B[0, j] * iw
            g01 += B[0, j] * B[1, j] * iw
            g11 += B[1, j] * B[1, j] * iw
    det = g00 * g11 - g01 * g01
    y0 = (g11 * r0 - g01 * r1) / det
    y1 = (g00 * r1 - g01 * r0) / det
    for j in range(n):
        if fixed[j] == 0:
            iw = 1.0 / (AP[A_WU + j] * AP[A_WU + j])
            out[j] = p[j] + (B[0, j] * y0 + B[1, j] * y1) * iw


@hot
def _gradient(n, B, nu, AP, p, u, j):
    """Half the gradient of the cost, component j: B^T W_v^2 (B u - nu) + eps W_u^2 (u - p)."""
    e0 = -nu[0]
    e1 = -nu[1]
    for k in range(n):
        e0 += B[0, k] * u[k]
        e1 += B[1, k] * u[k]
    v0 = AP[A_WV] * AP[A_WV]
    v1 = AP[A_WV + 1] * AP[A_WV + 1]
    return (B[0, j] * v0 * e0 + B[1, j] * v1 * e1
            + AP[A_EPS] * AP[A_WU + j] * AP[A_WU + j] * (u[j] - p[j]))


@hot
def _sanitise_bounds(n, lo, hi, ws):
    """Copy the bounds into ws; an empty interval (lo > hi) or a NaN bound cannot be met:
    such an input is held at the interval's midpoint (or its finite end) -- the documented
    fallback.  Returns True when that happened."""
    bad = False
    for j in range(n):
        a = lo[j]
        b = hi[j]
        if a != a:
            a = -np.inf
            bad = True
        if b != b:
            b = np.inf
            bad = True
        if a > b:
            m = 0.5 * (a + b)
            if not math.isfinite(m):
                m = a if math.isfinite(a) else b
            a = m
            b = m
            bad = True
        ws[W_LO + j] = a
        ws[W_HI + j] = b
    return bad


@hot
def active_set_qp(n, B, nu, lo_in, hi_in, AP, p, ws, iws, u):
    """The bounded problem, solved exactly by a primal active-set method (QCAT's wls_alloc).

    Warm start: the working set ``iws[IW_SET:]`` and the solution of the previous call.
    From a feasible point, each iteration solves the problem with the working set held at
    its bounds (:func:`_eqp`); if that point is feasible, inputs whose multiplier has the
    wrong sign are released, otherwise the step is cut at the first bound met, which joins
    the working set.  Strictly convex (eps > 0), so it ends at the unique KKT point; the
    iteration cap ``A_MAX_ITER`` ends it otherwise with a feasible iterate and FALLBACK.
    """
    bad = _sanitise_bounds(n, lo_in, hi_in, ws)
    lo = ws[W_LO:W_LO + 3]
    hi = ws[W_HI:W_HI + 3]
    x = ws[W_U:W_U + 3]
    ub = ws[W_UBAR:W_UBAR + 3]
    ws_set = iws[IW_SET:IW_SET + 3]
    have = ws[W_HAVE_PREV] != 0.0
    # feasible start consistent with the working set
    for j in range(n):
        if lo[j] == hi[j]:
            ws_set[j] = -1
        elif ws_set[j] == -1 and not math.isfinite(lo[j]):
            ws_set[j] = 0
        elif ws_set[j] == 1 and not math.isfinite(hi[j]):
            ws_set[j] = 0
        if ws_set[j] == -1:
            x[j] = lo[j]
        elif ws_set[j] == 1:
            x[j] = hi[j]
        else:
            x0 = ws[W_UPREV + j] if have else p[j]
            x[j] = min(max(x0, lo[j]), hi[j])
    scale = 1.0 + abs(nu[0]) + abs(nu[1])
    max_iter = int(AP[A_MAX_ITER])
    for _ in range(max_iter):
        _eqp(n, B, nu, AP, p, ws_set, x, ub)
        # largest feasible step from x towards ub
        alpha = 1.0
        block = -1
        for j in range(n):
            if ws_set[j] != 0:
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
                if ws_set[j] == 0:
                    x[j] += alpha * (ub[j] - x[j])
            if ub[block] < lo[block]:
                ws_set[block] = -1
                x[block] = lo[block]
            else:
                ws_set[block] = 1
                x[block] = hi[block]
            continue
        for j in range(n):
            x[j] = ub[j]
        # multipliers of the working set: release the most wrong-signed one
        worst = 0.0
        jw = -1
        for j in range(n):
            if ws_set[j] == 0 or lo[j] == hi[j]:
                continue
            g = _gradient(n, B, nu, AP, p, x, j)
            lam = g if ws_set[j] == -1 else -g  # >= 0 at the optimum
            if lam < worst - 1e-13 * scale:
                worst = lam
                jw = j
        if jw < 0:
            active = False
            for j in range(n):
                u[j] = x[j]
                ws[W_UPREV + j] = x[j]
                if ws_set[j] != 0 and lo[j] != hi[j]:  # a pinned input is no active bound
                    active = True
            ws[W_HAVE_PREV] = 1.0
            if bad:
                return FALLBACK
            return AT_BOUND if active else OK
        ws_set[jw] = 0
    for j in range(n):
        u[j] = x[j]
        ws[W_UPREV + j] = x[j]
    ws[W_HAVE_PREV] = 1.0
    return FALLBACK


@hot
def redistributed_pinv(n, B, nu, lo_in, hi_in, AP, p, ws, iws, u):
    """Redistributed pseudo-inverse (QCAT's cascaded generalised inverse).

    Allocate with the (weighted, eps-regularised) pseudo-inverse; inputs beyond a bound are
    fixed there and the rest re-allocated to what is left of nu, until none is beyond.
    Not optimal in general (a fixed input is never released) -- that is the method.
    """
    bad = _sanitise_bounds(n, lo_in, hi_in, ws)
    lo = ws[W_LO:W_LO + 3]
    hi = ws[W_HI:W_HI + 3]
    fixed = iws[IW_SET:IW_SET + 3]
    vals = ws[W_U:W_U + 3]
    for j in range(n):
        fixed[j] = 0
        if lo[j] == hi[j]:
            fixed[j] = -1
            vals[j] = lo[j]
    any_fixed = False
    for _ in range(n + 1):
        _eqp(n, B, nu, AP, p, fixed, vals, u)
        more = False
        for j in range(n):
            if fixed[j] == 0 and u[j] < lo[j]:
                fixed[j] = -1
                vals[j] = lo[j]
                more = True
            elif fixed[j] == 0 and u[j] > hi[j]:
                fixed[j] = 1
                vals[j] = hi[j]
                more = True
        if not more:
            break
        any_fixed = True
    for j in range(n):
        u[j] = min(max(u[j], lo[j]), hi[j])
    if bad:
        return FALLBACK
    return AT_BOUND if any_fixed else OK


@inlined
def allocate(method, n, B, nu, lo, hi, up, AP, ws, iws, u):
    """Dispatch to the method's kernel; fill u[:n] and return a status code."""
    use_pref = AP[A_PREF] != 0.0 or method == NULLSPACE
    finite = _finite2(nu)
    for j in range(n):
        if not (math.isfinite(B[0, j]) and math.isfinite(B[1, j])):
            finite = False
        if (use_pref or method == GAIT) and not math.isfinite(up[j]):
            finite = False
    if not finite:
        for j in range(n):
            u[j] = min(max(0.0, lo[j]), hi[j]) if lo[j] <= hi[j] else 0.0
        return NONFINITE
    tol = AP[A_SING_TOL]
    if method == PINV or method == WPINV or method == NULLSPACE:
        return weighted_pinv(n, B, nu, AP, method != PINV, up, use_pref, tol, u)
    p = ws[0:3]
    for j in range(n):
        p[j] = up[j] if use_pref else 0.0
    if method == QP:
        return active_set_qp(n, B, nu, lo, hi, AP, p, ws, iws, u)
    if method == RPI:
        return redistributed_pinv(n, B, nu, lo, hi, AP, p, ws, iws, u)
    if method == GAIT:
        if n == 2:  # the gait loop is scheduled already: a square inverse
            return gait_schedule(B, nu, tol, u)
        # Tilt rate held at the schedule, propellers by the bounded problem: the (eps-
        # regularised) square solve while it stays inside the limits, the best bounded one
        # when it cannot (the transient from the paper's initial state).
        glo = ws[W_GLO:W_GLO + 3]
        ghi = ws[W_GHI:W_GHI + 3]
        for j in range(2):
            glo[j] = lo[j]
            ghi[j] = hi[j]
        glo[2] = up[2]
        ghi[2] = up[2]
        st = active_set_qp(n, B, nu, glo, ghi, AP, p, ws, iws, u)
        if st == AT_BOUND:
            at = False
            for j in range(2):
                if iws[IW_SET + j] != 0:
                    at = True
            return AT_BOUND if at else OK
        return st
    return SINGULAR  # unknown method id: refuse rather than guess


def default_parameters() -> np.ndarray:
    AP = np.zeros(N_APARAMS)
    AP[A_EPS] = 1e-6
    AP[A_WU:A_WU + 3] = 1.0
    AP[A_WV:A_WV + 2] = 1.0
    AP[A_PREF] = 0.0
    AP[A_SING_TOL] = 1e-12
    AP[A_MAX_ITER] = 50
    return AP


def uses_preference(method: int, AP: np.ndarray) -> bool:
    """Whether ``method`` reads the loop's ``u_pref``; the loop computes it only then."""
    return bool(AP[A_PREF] != 0.0 or method in (NULLSPACE, GAIT))
