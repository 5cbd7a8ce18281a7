"""The standalone allocation API: one problem (:func:`allocate`) or many (:func:`allocate_many`).

For use outside any loop, e.g. to check a PX4 mixer or an allocator written for firmware::

    import numpy as np, tiltalloc
    B = np.random.default_rng(0).normal(size=(4, 6))
    res = tiltalloc.allocate(B, [1.0, 0, 0, 0], lo=-np.ones(6), hi=np.ones(6))
    res.u, res.status, res.iterations, res.working_set

Every problem is the form of design section 6,

    minimise ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2   subject to  lo <= u <= hi,

with ``W_u = diag(weights)``, ``W_v = diag(output_weights)``, ``eps = epsilon`` and
``u_p = u_pref`` (zero when not given), for any ``m <= 8`` objectives and ``n <= 16`` inputs.
The built-in methods run compiled (:mod:`.general`); a library method (``qp-osqp``,
``qp-daqp``, ...) runs through its library, in a Python loop.

Statuses (:class:`~tiltalloc.alloc.status.Status`, codes in ``status`` arrays):
``ok`` (0) solved; ``at_bound`` (1) solved with an input held at a bound (not counting
pinned inputs or ``lo = hi``); ``fallback`` (2) the active-set iteration cap was reached
(u is the last feasible iterate) or a library solver failed (u is ``u_p`` clipped);
``singular`` (3) ``pinv``/``wpinv``/``nullspace`` on a B of rank < m (u is still the
truncated minimum-norm least-squares solution, see :data:`.general.RANK_TOL`);
``nonfinite`` (4) non-finite B, nu, u_pref or u0 (u is 0 clipped to the bounds).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, shorten
from ..status import Status
from . import general as G
from . import kernel as K
from .base import AllocationProblem, AllocationResult, library_backends, make_allocator
from .library import BOUND_TOL

__all__ = ["allocate", "allocate_many", "AllocationBatch", "COMPILED_METHODS", "accepted_methods"]

COMPILED_METHODS: dict[str, int] = {"pinv": K.PINV, "wpinv": K.WPINV,
                                    "nullspace": K.NULLSPACE, "rpi": K.RPI, "qp": K.QP,
                                    "gait": K.GAIT}
"""The built-in methods and their kernel ids (all solved by :func:`.general.solve_many`)."""

_BOUNDED = ("qp", "rpi", "gait")


@dataclass
class AllocationBatch:
    """The results of :func:`allocate_many`, one row per problem.

    Attributes
    ----------
    u : ndarray, shape (N, n)
    status : ndarray of int, shape (N,)
        :class:`~tiltalloc.alloc.status.Status` codes.
    iterations : ndarray of int, shape (N,)
        Active-set iterations (qp, gait), redistribution rounds (rpi), Jacobi sweeps (pinv
        family); 0 for a library method or a non-finite problem.
    working_set : ndarray of int8, shape (N, n)
        -1 at lo, 0 free, +1 at hi (pinned inputs and ``lo = hi``: -1).
    """

    u: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    working_set: np.ndarray

    @property
    def status_names(self) -> list[str]:
        return [Status(int(s)).label for s in self.status]

    def __len__(self) -> int:
        return len(self.status)


def accepted_methods() -> list[str]:
    """The built-in methods, then the installed library backends (nothing imported)."""
    return list(COMPILED_METHODS) + sorted(library_backends())


# --- validation --------------------------------------------------------------------------------

def _array(name: str, value: Any, dtype=float) -> np.ndarray:
    """``value`` as a C-contiguous array of ``dtype`` (no copy when it is one already: the
    solvers only read their inputs)."""
    try:
        return np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be an array of numbers, not {shorten(value)}") from None


def _per_problem(name: str, value: Any, N: int, k: int, default: float | None,
                 what: str, dtype=float) -> np.ndarray:
    """``value`` as an (N' x k) array, N' = 1 (shared) or N (stacked); None -> default."""
    if value is None:
        return np.full((1, k), default, dtype=dtype)
    a = _array(name, value, dtype)
    if a.ndim == 0 and k == 1:
        a = a.reshape(1, 1)
    if a.ndim == 1 and a.shape == (k,):
        return a[None, :]
    if a.ndim == 2 and a.shape[1] == k and a.shape[0] in (1, N):
        return a
    stacked = f" or ({N}, {k}) stacked" if N > 1 else ""
    raise ConfigError(f"{name} must have shape ({k},){stacked} ({what}), not {a.shape}")


def _positive(name: str, a: np.ndarray) -> None:
    if np.all(a > 0.0) and np.all(a < np.inf):  # false for NaN too
        return
    bad = ~(np.isfinite(a) & (a > 0))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(f"{name}{list(idx)} = {float(a[idx])!r} must be finite and > 0")


@dataclass
class _Problems:
    m: int
    n: int
    N: int
    B: np.ndarray
    nu: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    wu: np.ndarray
    wv: np.ndarray
    eps: np.ndarray
    up: np.ndarray
    use_pref: bool
    u0: np.ndarray
    have_u0: bool
    wset: np.ndarray
    pin_matrix: np.ndarray | None
    pin_values: np.ndarray | None


def _prepare(B, nu, lo, hi, method, weights, output_weights, epsilon, u_pref, u0, pin,
             pin_values, working_set, many: bool) -> _Problems:
    # a built-in name needs no look-up of the installed libraries (~0.1 ms a call)
    if not isinstance(method, str) or (method not in COMPILED_METHODS
                                       and method not in accepted_methods()):
        raise ConfigError(f"unknown method {shorten(method)}; accepted: "
                          f"{', '.join(accepted_methods())}")
    B = _array("B", B)
    nu = _array("nu", nu)
    if many:
        if nu.ndim != 2:
            raise ConfigError(f"nu must have shape (N, m) (one row per problem), not {nu.shape}")
        N, m = nu.shape
        if B.ndim == 2:
            B = B[None]
        if B.ndim != 3 or B.shape[0] not in (1, N) or B.shape[1] != m:
            raise ConfigError(f"B must have shape ({m}, n) shared or ({N}, {m}, n) stacked, "
                              f"not {B.shape}")
    else:
        if B.ndim != 2:
            raise ConfigError(f"B must be a 2-D array (m objectives x n inputs), not of shape "
                              f"{B.shape}")
        m = B.shape[0]
        if nu.ndim == 0 and m == 1:
            nu = nu.reshape(1)
        if nu.shape != (m,):
            raise ConfigError(f"nu must have shape ({m},) (one entry per row of B), not "
                              f"{nu.shape}")
        N = 1
        B, nu = B[None], nu[None]
    n = B.shape[2]
    if N < 1:
        raise ConfigError("no problems given (nu has no rows)")
    if not (1 <= m <= G.MAX_M and 1 <= n <= G.MAX_N):
        raise ConfigError(f"B is {m} x {n}; accepted: 1 to {G.MAX_M} objectives (rows) and 1 "
                          f"to {G.MAX_N} inputs (columns)")
    lo = _per_problem("lo", lo, N, n, -np.inf, "one bound per input")
    hi = _per_problem("hi", hi, N, n, np.inf, "one bound per input")
    wu = _per_problem("weights", weights, N, n, 1.0, "W_u, one per input")
    wv = _per_problem("output_weights", output_weights, N, m, 1.0, "W_v, one per objective")
    eps = _array("epsilon", 1e-6 if epsilon is None else epsilon).reshape(-1)
    if eps.shape[0] not in (1, N):
        raise ConfigError(f"epsilon must be a number or have shape ({N},), not {eps.shape}")
    if not G.inputs_ok(lo, hi, wu, wv, eps):  # one compiled pass; numpy names the problem
        _check_values(lo, hi, wu, wv, eps, many)
    up = _per_problem("u_pref", u_pref, N, n, 0.0, "one per input")
    x0 = _per_problem("u0", u0, N, n, 0.0, "one per input")
    if working_set is None:
        wset = np.zeros((1, n), dtype=np.int64)
    else:
        w = np.asarray(working_set)
        if w.dtype.kind in "iu":  # integers (as results return it): no round trip via float
            w = _per_problem("working_set", w, N, n, 0, "-1, 0 or +1 per input", np.int64)
            ok = w.size == 0 or (w.min() >= -1 and w.max() <= 1)
        else:
            w = _per_problem("working_set", working_set, N, n, 0.0, "-1, 0 or +1 per input")
            ok = np.all(np.abs(w) <= 1.0) and np.all(w == np.rint(w))
        if not ok:
            raise ConfigError("working_set entries must be -1 (at lo), 0 (free) or +1 (at hi)")
        wset = w.astype(np.int64, copy=False)
    P = _Problems(m, n, N, B, nu, lo, hi, wu, wv, eps, up, u_pref is not None, x0,
                  u0 is not None, wset, None, None)
    _prepare_pins(P, method, pin, pin_values)
    return P


def _check_values(lo, hi, wu, wv, eps, many: bool) -> None:
    """Raise the ConfigError that names the first bad value (after :func:`.general.inputs_ok`
    found one)."""
    for name, a in (("lo", lo), ("hi", hi)):
        if np.isnan(a).any():
            idx = [int(i) for i in np.argwhere(np.isnan(a))[0]]
            raise ConfigError(f"{name}{_where(idx, many)} is NaN; give a number or ±inf")
    lo_b, hi_b = np.broadcast_arrays(lo, hi)
    bad = lo_b > hi_b
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        at = f"problem {i}, input {j}" if many else f"input {j}"
        raise ConfigError(f"lo > hi at {at} ({float(lo_b[i, j])!r} > "
                          f"{float(hi_b[i, j])!r}); every lower bound must be <= its upper bound")
    _positive("weights", wu)
    _positive("output_weights", wv)
    _positive("epsilon", eps)


def _where(idx: list[int], many: bool) -> str:
    return f"[{idx[0]}, {idx[1]}]" if many else f"[{idx[1]}]"


def _prepare_pins(P: _Problems, method: str, pin, pin_values) -> None:
    """Index pins become lo = hi = pin_values (the pin overrides the box, as the planar gait
    does); a matrix pin is kept for :func:`_solve_matrix_pins`."""
    if pin is None:
        if pin_values is not None:
            raise ConfigError("pin_values given without pin")
        if method == "gait":
            raise ConfigError("method 'gait' needs pin (input indices, or a k x n matrix C "
                              "with C u = pin_values) and pin_values")
        return
    if method not in ("gait", "qp") and not method.startswith("qp-"):
        raise ConfigError(f"pin applies to the methods gait, qp and qp-<backend>, not "
                          f"{method!r}")
    C = _array("pin", pin)
    if pin_values is None:
        raise ConfigError("pin needs pin_values (the values the pinned inputs take)")
    if C.ndim == 1:
        if C.size and (not np.all(C == np.round(C)) or C.min() < 0 or C.max() >= P.n):
            raise ConfigError(f"pin indices must be integers in 0..{P.n - 1}, not "
                              f"{shorten(pin)}")
        idx = C.astype(np.int64)
        if len(set(idx.tolist())) != len(idx):
            raise ConfigError(f"pin indices must be distinct, not {shorten(pin)}")
        vals = _per_problem("pin_values", pin_values, P.N, len(idx), 0.0, "one per pin")
        if len(idx) and not np.isfinite(vals).all():
            raise ConfigError("pin_values must be finite")
        lo = np.repeat(P.lo, vals.shape[0], axis=0) if P.lo.shape[0] < vals.shape[0] else P.lo
        hi = np.repeat(P.hi, vals.shape[0], axis=0) if P.hi.shape[0] < vals.shape[0] else P.hi
        lo, hi = lo.copy(), hi.copy()
        lo[:, idx] = vals
        hi[:, idx] = vals
        P.lo, P.hi = lo, hi
        return
    if C.ndim != 2 or C.shape[1] != P.n or not 1 <= C.shape[0] <= P.n:
        raise ConfigError(f"pin must be input indices or a k x {P.n} matrix (k <= {P.n}), not "
                          f"of shape {C.shape}")
    if method != "gait":
        raise ConfigError("a pin matrix applies to method 'gait' only")
    if not np.isfinite(C).all():
        raise ConfigError("pin matrix must be finite")
    s = np.linalg.svd(C, compute_uv=False)
    if s[-1] <= G.RANK_TOL * s[0]:
        raise ConfigError(f"pin matrix has rank < {C.shape[0]} (sigma_min/sigma_max = "
                          f"{s[-1] / s[0]:.3g}); give independent rows")
    vals = _per_problem("pin_values", pin_values, P.N, C.shape[0], 0.0, "one per row of pin")
    if not np.isfinite(vals).all():
        raise ConfigError("pin_values must be finite")
    P.pin_matrix, P.pin_values = C, vals


# --- solving ----------------------------------------------------------------------------------

def _nonfinite(P: _Problems) -> np.ndarray:
    """Per problem: True where B, nu, u_pref (when given) or u0 (when given) is not finite."""
    ok = np.isfinite(P.B).all(axis=(1, 2))[:, None] & np.isfinite(P.nu).all(axis=1)[:, None]
    if P.use_pref:
        ok = ok & np.isfinite(P.up).all(axis=1)[:, None]
    if P.have_u0:
        ok = ok & np.isfinite(P.u0).all(axis=1)[:, None]
    return ~np.broadcast_to(ok[:, 0], (P.N,))


def _message(P: _Problems, i: int) -> str:
    def bad(a):
        return not np.isfinite(a[i if a.shape[0] > 1 else 0]).all()
    names = [n for n, a, used in (("B", P.B, True), ("nu", P.nu, True),
                                  ("u_pref", P.up, P.use_pref), ("u0", P.u0, P.have_u0))
             if used and bad(a)]
    return (f"non-finite entries in {', '.join(names)}; u is 0 clipped to the bounds"
            if names else "")


def _solve_compiled(P: _Problems, method: str, rank_tol: float, max_iter: int) -> AllocationBatch:
    U = np.zeros((P.N, P.n))
    status = np.zeros(P.N, dtype=np.int64)
    iters = np.zeros(P.N, dtype=np.int64)
    wout = np.zeros((P.N, P.n), dtype=np.int64)
    kid = COMPILED_METHODS[method]
    if P.pin_matrix is not None:
        _solve_matrix_pins(P, U, status, iters, wout, max_iter)
    else:
        A, T, ir, vec, perm = G.workspace(P.m, P.n)
        G.solve_many(kid, P.m, P.n, np.ascontiguousarray(P.B), P.nu, P.lo, P.hi, P.wu, P.wv,
                     P.eps, P.up, P.use_pref or method == "nullspace", P.u0, P.have_u0,
                     P.wset, float(rank_tol), int(max_iter), A, T, ir, vec, perm, U, status,
                     iters, wout)
    return AllocationBatch(U, status, iters, wout.astype(np.int8))


def _lsq_stack(P: _Problems) -> tuple[np.ndarray, np.ndarray]:
    """A = [W_v B; sqrt(eps) W_u] (N, m+n, n) and b = [W_v nu; sqrt(eps) W_u u_p] (N, m+n),
    non-finite data set to 0 (those problems get the nonfinite status)."""
    N, m, n = P.N, P.m, P.n
    Bs = np.where(np.isfinite(P.B), P.B, 0.0)
    nus = np.where(np.isfinite(P.nu), P.nu, 0.0)
    ups = np.where(np.isfinite(P.up), P.up, 0.0)
    rw = np.sqrt(P.eps)[:, None] * P.wu                              # (N' or 1, n)
    A = np.zeros((N, m + n, n))
    A[:, :m] = P.wv[:, :, None] * Bs
    A[:, m:] = rw[:, None, :] * np.eye(n)[None]
    b = np.zeros((N, m + n))
    b[:, :m] = P.wv * nus
    b[:, m:] = rw * ups
    return A, b


def _ls_many(A, b, lo, hi, x0, max_iter):
    """The compiled bounded least squares over stacked (A, b); (z, status, iterations, ws)."""
    N, M, n = A.shape
    Z = np.zeros((N, n))
    st = np.zeros(N, dtype=np.int64)
    it = np.zeros(N, dtype=np.int64)
    ws = np.zeros((N, n), dtype=np.int64)
    G.solve_ls_many(np.ascontiguousarray(A), np.ascontiguousarray(b), np.ascontiguousarray(lo),
                    np.ascontiguousarray(hi), np.ascontiguousarray(x0), int(max_iter),
                    np.zeros((M, max(M, n + 1))), np.zeros((2, M), dtype=np.int64),
                    np.zeros((G.N_VEC, M)), np.zeros(n, dtype=np.int64), Z, st, it, ws)
    return Z, st, it, ws


#: outer iterations of the augmented Lagrangian of bounded matrix pins, its stop test, and
#: how far its penalty may grow (a factor over the first)
_ALM_ITER = 60
_ALM_TOL = 1e-13
_ALM_RHO_GROWTH_MAX = 1e6


def _solve_matrix_pins(P: _Problems, U, status, iters, wout, max_iter) -> None:
    """``gait`` with C u = d.

    Without finite bounds: u = u_c + N z (N an orthonormal basis of null(C), u_c = C^+ d),
    then the least squares in z, solved compiled on A N by its QR: exact in one step.

    With bounds: the method of multipliers around the exact bounded solver.  Each outer
    step solves ``min ||A u - b||^2 + mu^T (C u - d) + rho ||C u - d||^2`` over the box
    exactly (the compiled active set on ``[A; sqrt(rho) C]``), then
    ``mu += 2 rho (C u - d)``; it stops when ``|C u - d|`` is at rounding level
    (``1e-13 (|d| + |C| |u|)``), where u with the box multipliers meets the KKT conditions of
    the pinned problem.  ``rho = 100 |A|^2 / |C|^2`` at first, ten times more after each
    step that leaves more than a quarter of the previous violation (up to 1e6 times the
    first).  Pins that the box cannot meet, or no
    convergence in 60 steps: status ``fallback`` with the last iterate.
    """
    C, d = P.pin_matrix, P.pin_values
    k, n, N = C.shape[0], P.n, P.N
    bad = _nonfinite(P)
    A, b = _lsq_stack(P)
    d = np.broadcast_to(d, (N, k))
    lo = np.broadcast_to(P.lo, (N, n))
    hi = np.broadcast_to(P.hi, (N, n))
    if not (np.isfinite(lo).any() or np.isfinite(hi).any()):
        _, _, Vt = np.linalg.svd(C)
        Nb = Vt[k:].T                                   # n x (n - k)
        uc = d @ np.linalg.pinv(C).T                     # (N, n)
        if n == k:
            U[:] = uc
        else:
            br = b - np.einsum("imn,in->im", A, uc)
            inf = np.full((N, n - k), np.inf)
            Z, st, it, _ = _ls_many(A @ Nb, br, -inf, inf, np.zeros((N, n - k)), max_iter)
            U[:] = uc + Z @ Nb.T
            status[:] = st
            iters[:] = it
        wout[:] = 0
    else:
        rho = 100.0 * np.sum(A * A, axis=(1, 2)) / np.sum(C * C)     # (N,)
        rho_max = rho * _ALM_RHO_GROWTH_MAX
        sr = np.sqrt(rho)
        Aaug = np.concatenate([A, sr[:, None, None] * C[None]], axis=1)
        last = np.full(N, np.inf)                      # the previous step's |C u - d|
        mu = np.zeros((N, k))
        x = np.where(np.isfinite(P.u0), P.u0, 0.0) if P.have_u0 else np.zeros((N, n))
        x = np.clip(np.broadcast_to(x, (N, n)), lo, hi)
        done = np.zeros(N, dtype=bool)
        st = np.full(N, int(Status.FALLBACK), dtype=np.int64)
        for _ in range(_ALM_ITER):
            todo = ~done
            baug = np.concatenate([b[todo], sr[todo, None] * (d[todo] - mu[todo]
                                                              / (2 * rho[todo, None]))], axis=1)
            Z, s_, it, ws = _ls_many(Aaug[todo], baug, lo[todo], hi[todo], x[todo], max_iter)
            x[todo] = Z
            iters[todo] += it
            wout[todo] = ws
            viol = Z @ C.T - d[todo]
            mu[todo] += 2 * rho[todo, None] * viol
            scale = np.abs(d[todo]).max(axis=1) + np.abs(C).max() * np.abs(Z).max(axis=1)
            vmax = np.abs(viol).max(axis=1)
            ok = (vmax <= _ALM_TOL * (1.0 + scale)) & (s_ <= Status.AT_BOUND)
            idx = np.flatnonzero(todo)[ok]
            st[idx] = s_[ok]
            done[idx] = True
            if done.all():
                break
            # the usual rule: a step that does not cut the violation to a quarter raises rho
            # tenfold (a pin whose inputs B weighs heavily moves only slowly at the first rho)
            slow = np.flatnonzero(todo)[~ok & (vmax > 0.25 * last[todo])]
            slow = slow[rho[slow] < rho_max[slow]]
            last[todo] = vmax
            if slow.size:
                rho[slow] *= 10.0
                sr[slow] = np.sqrt(rho[slow])
                Aaug[slow, A.shape[1]:] = sr[slow, None, None] * C[None]
        U[:] = x
        status[:] = st
    if bad.any():
        U[bad] = np.clip(0.0, lo[bad], hi[bad])
        status[bad] = int(Status.NONFINITE)
        iters[bad] = 0
        wout[bad] = 0


def _solve_library(P: _Problems, method: str) -> AllocationBatch:
    U = np.zeros((P.N, P.n))
    status = np.zeros(P.N, dtype=np.int64)
    wout = np.zeros((P.N, P.n), dtype=np.int8)
    shared = P.wu.shape[0] == 1 and P.wv.shape[0] == 1 and P.eps.shape[0] == 1
    alloc = None

    def row(a, i):
        return a[i if a.shape[0] > 1 else 0]

    for i in range(P.N):
        if alloc is None or not shared:
            alloc = make_allocator(method, epsilon=float(row(P.eps, i)),
                                   weights=row(P.wu, i).tolist(),
                                   output_weights=row(P.wv, i).tolist(),
                                   use_preference=P.use_pref)
        lo, hi = row(P.lo, i), row(P.hi, i)
        res = alloc.allocate(AllocationProblem(row(P.B, i), row(P.nu, i), lo, hi, row(P.up, i)))
        u = np.asarray(res.u, dtype=float)
        U[i] = u
        status[i] = int(res.status)
        tol = BOUND_TOL * (1.0 + np.abs(u))
        free = lo != hi
        wout[i] = np.where(free & (np.abs(u - lo) <= tol), -1,
                           np.where(free & (np.abs(u - hi) <= tol), 1, 0))
        wout[i][~free] = -1
    return AllocationBatch(U, status, np.zeros(P.N, dtype=np.int64), wout)


def _run(B, nu, lo, hi, method, weights, output_weights, epsilon, u_pref, u0, pin, pin_values,
         working_set, rank_tol, max_iter, many) -> tuple[_Problems, AllocationBatch]:
    if not (isinstance(rank_tol, (int, float)) and 0.0 < rank_tol < 1.0):
        raise ConfigError(f"rank_tol must be a number in (0, 1), not {shorten(rank_tol)}")
    if not isinstance(max_iter, (int, np.integer)) or isinstance(max_iter, bool) or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1, not {shorten(max_iter)}")
    P = _prepare(B, nu, lo, hi, method, weights, output_weights, epsilon, u_pref, u0, pin,
                 pin_values, working_set, many)
    if method in COMPILED_METHODS:
        out = _solve_compiled(P, method, rank_tol, max_iter)
    else:
        out = _solve_library(P, method)
    return P, out


def allocate(B, nu, lo=None, hi=None, *, method: str = "qp", weights=None, output_weights=None,
             epsilon: float = 1e-6, u_pref=None, u0=None, pin=None, pin_values=None,
             working_set=None, rank_tol: float = G.RANK_TOL,
             max_iter: int = G.MAX_ITER) -> AllocationResult:
    """Solve one allocation problem ``min ||W_v (B u - nu)||^2 + eps ||W_u (u - u_p)||^2``,
    ``lo <= u <= hi``.

    Parameters
    ----------
    B : array_like, shape (m, n)
        Effectiveness, m <= 8 objectives, n <= 16 inputs; any rank.
    nu : array_like, shape (m,)
        Virtual command.
    lo, hi : array_like, shape (n,), optional
        Bounds (default unbounded; ±inf allowed).  ``pinv``, ``wpinv``, ``nullspace`` ignore
        them.
    method : str
        ``qp`` (exact, active set), ``gait`` (``qp`` with inputs pinned), ``rpi``, ``pinv``,
        ``wpinv``, ``nullspace``, or a library backend (``qp-osqp``, ``qp-daqp``, ...: see
        :func:`accepted_methods`).
    weights, output_weights : array_like, optional
        Diagonals of W_u (n) and W_v (m), finite and > 0; default ones.
    epsilon : float
        The weight eps > 0 of the preference term.
    u_pref : array_like, shape (n,), optional
        u_p (default zero); ``nullspace`` adds its null-space part.
    u0 : array_like, shape (n,), optional
        Starting point of ``qp``/``gait`` (clipped to the bounds; default ``u_pref`` or 0).
    pin, pin_values : optional
        ``gait`` (and ``qp``, ``qp-<backend>``): ``pin`` input indices held at
        ``pin_values`` (overriding their bounds), the rest solved exactly with its bounds;
        or ``pin`` a k x n matrix C of full row rank with ``C u = pin_values`` (``gait``,
        unbounded problems only).
    working_set : array_like of int, shape (n,), optional
        Warm start of ``qp``/``gait``: -1 at lo, 0 free, +1 at hi (default all free: a cold
        start from ``u0``).
    rank_tol : float
        Relative rank tolerance of the pinv family: singular values
        ``<= rank_tol * sigma_max`` are dropped.
    max_iter : int
        Active-set iteration cap.

    Returns
    -------
    AllocationResult
        ``u``, ``status``, ``iterations``, ``working_set`` and ``message``.

    Raises
    ------
    ConfigError
        For bad input (shapes, sizes, lo > hi, weights <= 0, unknown method), before solving.
    """
    P, out = _run(B, nu, lo, hi, method, weights, output_weights, epsilon, u_pref, u0, pin,
                  pin_values, working_set, rank_tol, max_iter, many=False)
    st = Status(int(out.status[0]))
    msg = _message(P, 0) if st == Status.NONFINITE else ""
    if st == Status.SINGULAR:
        msg = (f"B has rank < {P.m} (relative tolerance {rank_tol:g}); u is the minimum-norm "
               "least-squares solution")
    elif st == Status.FALLBACK and P.pin_matrix is not None:
        msg = ("the pins C u = pin_values were not met inside the bounds (infeasible, or no "
               "convergence); u is the last iterate")
    elif st == Status.FALLBACK and method in _BOUNDED:
        msg = f"the active-set iteration cap ({max_iter}) was reached; u is the last iterate"
    return AllocationResult(out.u[0].copy(), st, int(out.iterations[0]),
                            out.working_set[0].copy(), msg)


def allocate_many(B, nu, lo=None, hi=None, *, method: str = "qp", weights=None,
                  output_weights=None, epsilon=1e-6, u_pref=None, u0=None, pin=None,
                  pin_values=None, working_set=None, rank_tol: float = G.RANK_TOL,
                  max_iter: int = G.MAX_ITER) -> AllocationBatch:
    """:func:`allocate` over N problems in one compiled loop (a Python loop for a library
    method).

    ``nu`` has shape (N, m): its leading axis is the problem.  ``B`` is (m, n) shared or
    (N, m, n); ``lo``, ``hi``, ``u_pref``, ``u0``, ``weights``, ``working_set`` (n),
    ``output_weights`` (m), ``pin_values`` (k) and ``epsilon`` (scalar) are each shared or
    stacked with a leading axis N; ``pin`` is shared.  Otherwise as :func:`allocate`.

    Returns
    -------
    AllocationBatch
        Arrays ``u`` (N, n), ``status`` (N,), ``iterations`` (N,), ``working_set`` (N, n).
    """
    _, out = _run(B, nu, lo, hi, method, weights, output_weights, epsilon, u_pref, u0, pin,
                  pin_values, working_set, rank_tol, max_iter, many=True)
    return out

