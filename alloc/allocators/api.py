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
#: its penalty: rho grows by _ALM_GROW where |C u - d| fell by less than _ALM_SLOW in a
#: step, up to _ALM_RHO_MAX times its start (1e6 left pins that hang on inputs moving C u by
#: 1e-6 of |C| unmet after 60 steps; what 1e12 costs the penalised steps in rounding, the
#: exact solve on their working set takes back wherever it checks out)
_ALM_GROW = 10.0
_ALM_SLOW = 0.25
_ALM_RHO_MAX = 1e12


def _pins_met(C: np.ndarray, d: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Rows of U (N, n) with ``|C u - d|`` at rounding level, ``1e-13 (1 + |d| + |C| |u|)``."""
    scale = np.abs(d).max(axis=1) + np.abs(C).max() * np.abs(U).max(axis=1)
    return np.abs(U @ C.T - d).max(axis=1) <= _ALM_TOL * (1.0 + scale)


def _pinned_optimum(A, b, C, d, lo, hi, ws):
    """The exact minimiser of ``||A u - b||`` with ``C u = d`` and the inputs of the working
    set ``ws`` held at their bounds, if it is the bounded problem's: (u, working set), else
    None.

    The free inputs are ``z_p + N w`` (``z_p`` the least-norm solution of the pins on them,
    N an orthonormal basis of their null space, both from the SVD of C on the free inputs)
    and w the least squares on ``A N``.  It is the optimum where it meets the pins inside
    the box (clipped to it, and ``|C u - d|`` then at the level of the stop test) and the
    held inputs' multipliers, with the pins' multipliers from the free inputs' gradient,
    have the signs of a minimum (to 1e-9 of the terms that make them).  None where the pins
    leave no freedom to solve for (C on the free inputs of rank < k) or a test fails.
    """
    k = C.shape[0]
    free = ws == 0
    u = np.where(ws > 0, hi, lo)
    u[free] = 0.0
    CF = C[:, free]
    if CF.shape[1] < k:
        return None
    Uc, sc, Vt = np.linalg.svd(CF)
    if sc[-1] <= 1e-12 * np.abs(C).max():
        return None
    e = d - C[:, ~free] @ u[~free]
    z = Vt[:k].T @ ((Uc.T @ e) / sc)
    if CF.shape[1] > k:
        AN = A[:, free] @ Vt[k:].T
        z += Vt[k:].T @ np.linalg.lstsq(AN, b - A @ u - A[:, free] @ z, rcond=None)[0]
    u[free] = np.clip(z, lo[free], hi[free])
    if not _pins_met(C, d[None], u[None])[0]:
        return None
    out = ws.copy()
    out[free & (u <= lo)] = -1
    out[free & (u >= hi)] = 1
    res = A @ u - b
    g = 2.0 * A.T @ res
    mu = -Uc @ ((Vt[:k] @ g[free]) / sc)
    g += C.T @ mu
    tol = 1e-9 * (2.0 * np.abs(A).T @ (np.abs(A @ u) + np.abs(b)) + np.abs(C).T @ np.abs(mu))
    held = (ws != 0) & (lo != hi)
    if np.any(held & (ws < 0) & (g < -tol)) or np.any(held & (ws > 0) & (g > tol)):
        return None
    return u, out


def _solve_matrix_pins(P: _Problems, U, status, iters, wout, max_iter) -> None:
    """``gait`` with C u = d.

    Without finite bounds: u = u_c + N z (N an orthonormal basis of null(C), u_c = C^+ d),
    then the least squares in z, solved compiled on A N by its QR: exact in one step.

    With bounds: the method of multipliers around the exact bounded solver.  Each outer
    step solves ``min ||A u - b||^2 + mu^T (C u - d) + rho ||C u - d||^2`` over the box
    exactly (the compiled active set on ``[A; sqrt(rho) C]``), then
    ``mu += 2 rho (C u - d)``.  ``rho`` starts at ``100 |A|^2 / |C|^2`` and grows tenfold
    (up to 1e12 times its start) after a step that cut ``|C u - d|`` by less than 4: the
    steps shrink the violation by about ``h / (h + rho c^2)``, with h the curvature of the
    objective and c the size of C along the inputs the box leaves free, and c can be far
    below ``|C|`` (pins met only at, or next to, a corner of the box, where the free inputs
    are the ones C barely moves: a fixed rho then needed hundreds of steps).

    A step's working set that held for two steps, or one whose step met the pins, is tried
    exactly (:func:`_pinned_optimum`: the pinned least squares on its free inputs, checked
    for the box and the multipliers' signs); that, or a step with ``|C u - d|`` at rounding
    level (``1e-13 (1 + |d| + |C| |u|)``), ends the iteration.  Pins that the box cannot
    meet, or no end in 60 steps: status ``fallback`` with the last iterate.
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
        rho_max = _ALM_RHO_MAX * rho
        mu = np.zeros((N, k))
        x = np.where(np.isfinite(P.u0), P.u0, 0.0) if P.have_u0 else np.zeros((N, n))
        x = np.clip(np.broadcast_to(x, (N, n)), lo, hi)
        done = np.zeros(N, dtype=bool)
        last = np.full(N, np.inf)                      # |C u - d| of the step before
        st = np.full(N, int(Status.FALLBACK), dtype=np.int64)
        prev = np.full((N, n), 2, dtype=np.int64)      # the working set of the step before
        for _ in range(_ALM_ITER):
            todo = ~done
            sr = np.sqrt(rho[todo])
            Aaug = np.concatenate([A[todo], sr[:, None, None] * C[None]], axis=1)
            baug = np.concatenate([b[todo], sr[:, None] * (d[todo] - mu[todo]
                                                           / (2 * rho[todo, None]))], axis=1)
            Z, s_, it, ws = _ls_many(Aaug, baug, lo[todo], hi[todo], x[todo], max_iter)
            x[todo] = Z
            iters[todo] += it
            wout[todo] = ws
            viol = Z @ C.T - d[todo]
            mu[todo] += 2 * rho[todo, None] * viol
            vmax = np.abs(viol).max(axis=1)
            ok = _pins_met(C, d[todo], Z) & (s_ <= Status.AT_BOUND)
            met = np.zeros(N, dtype=bool)
            met[np.flatnonzero(todo)[ok]] = True
            st[met] = s_[ok]
            # the exact solve on the working set: where the pins are met (to the rounding of
            # the solve, not of a penalised step with rho up to 1e12 |A|^2/|C|^2), and where
            # a working set held for two steps (likely the optimum's: it ends the iteration)
            for i in np.flatnonzero(met | (todo & np.all(wout == prev, axis=1))):
                got = _pinned_optimum(A[i], b[i], C, d[i], lo[i], hi[i], wout[i])
                if got is not None:
                    x[i], wout[i] = got
                    at = (wout[i] != 0) & (lo[i] != hi[i])
                    st[i] = int(Status.AT_BOUND if at.any() else Status.OK)
                    met[i] = True
            done |= met
            prev[todo] = wout[todo]
            slow = np.flatnonzero(todo)[vmax > _ALM_SLOW * last[todo]]
            rho[slow] = np.minimum(_ALM_GROW * rho[slow], rho_max[slow])
            last[todo] = vmax
            if done.all():
                break
        U[:] = x
        status[:] = st
    if bad.any():
        U[bad] = np.clip(0.0, lo[bad], hi[bad])
        status[bad] = int(Status.NONFINITE)
        iters[bad] = 0
        wout[bad] = 0


def _pin_gap(C: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float | None:
    """The least ``max |C u - d|`` over ``lo <= u <= hi``, by HiGHS (a linear program in
    (u, t): min t, -t <= C u - d <= t), independent of the multipliers; None if HiGHS fails.
    It tells a ``fallback`` of matrix pins that the box cannot meet from a non-convergence."""
    # scipy.optimize is heavy to import and needed only on this failure path
    from scipy.optimize import linprog

    k, n = C.shape
    ones = np.ones((k, 1))
    G = np.block([[C, -ones], [-C, -ones]])
    h = np.concatenate([d, -d])
    bounds = [(a if np.isfinite(a) else None, z if np.isfinite(z) else None)
              for a, z in zip(lo, hi, strict=True)] + [(0.0, None)]
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    res = linprog(cost, A_ub=G, b_ub=h, bounds=bounds, method="highs")
    return float(res.x[-1]) if res.status == 0 else None


def _pin_message(P: _Problems, max_iter: int) -> str:
    """Why the matrix pins of problem 0 fell back: the box cannot meet them (by how much),
    or the method of multipliers did not converge."""
    C, d = P.pin_matrix, P.pin_values[0]
    gap = _pin_gap(C, d, P.lo[0], P.hi[0])
    box = np.concatenate([P.lo[0], P.hi[0]])
    box = box[np.isfinite(box)]
    # HiGHS meets its constraints to 1e-7 (absolute, on C u - d and the bounds)
    tol = 1e-7 * (1.0 + np.abs(d).max() + np.abs(C).sum(axis=1).max()
                  * max(1.0, np.abs(box).max(initial=0.0)))
    if gap is None:
        return ("the pins C u = pin_values were not met inside the bounds (infeasible, or no "
                "convergence); u is the last iterate")
    if gap > tol:
        return (f"the pins C u = pin_values cannot be met inside the bounds: the closest C u "
                f"there misses pin_values by {gap:.3g} (max norm); u is the last iterate")
    return (f"the pins C u = pin_values were not met in {_ALM_ITER} steps of the method of "
            f"multipliers (active-set solves of at most {max_iter} iterations each), though "
            f"inside the bounds C u comes within {gap:.1g} of them (a linear program); u is "
            "the last iterate")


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
        or ``pin`` a k x n matrix C of full row rank with ``C u = pin_values`` (``gait``;
        with finite bounds by the method of multipliers, which falls back, saying why, on
        pins the bounds cannot meet).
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
        msg = _pin_message(P, max_iter)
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

