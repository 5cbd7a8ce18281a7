"""The Floquet analysis's numerics: the field's Jacobian and the Magnus integrator.

Shared by :mod:`.floquet` (the monodromy), :mod:`.floquet_systems` (the charts) and
:mod:`.floquet_margins` (the perturbed periodic loops).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm
from threadpoolctl import ThreadpoolController

__all__ = ["field_jacobian", "magnus", "magnus_omega", "expm_taylor", "expm_stack",
           "ordered_product", "one_blas_thread", "FD_REL", "FD_REL4", "MAGNUS_STEPS", "GAUSS"]

FD_REL = 1e-6         # central-difference step of the field's Jacobian, relative to |x_j|
FD_REL4 = 1e-3        # the same for the fourth-order stencil


def field_jacobian(fun, t: float, x: np.ndarray, scale: np.ndarray, order: int = 2
                   ) -> np.ndarray:
    """``d fun(t, x) / dx`` by central differences, step ``rel * max(scale_j, |x_j|)``:
    second order (``rel`` = FD_REL) or fourth order (``rel`` = FD_REL4, the five-point
    stencil: rounding ~1e-13 instead of ~1e-10, which a defective triple multiplier
    would turn into a 1e-4 instead of a 1e-3 spread, by the cube root)."""
    cols = []
    for j in range(len(x)):
        h = (FD_REL if order == 2 else FD_REL4) * max(scale[j], abs(x[j]))
        e = np.zeros(len(x))
        e[j] = h
        d1 = fun(t, x + e) - fun(t, x - e)
        if order == 2:
            cols.append(d1 / (2.0 * h))
        else:
            d2 = fun(t, x + 2.0 * e) - fun(t, x - 2.0 * e)
            cols.append((8.0 * d1 - d2) / (12.0 * h))
    return np.array(cols).T


MAGNUS_STEPS = 120
GAUSS = (0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0)


def expm_taylor(A: np.ndarray) -> np.ndarray:
    """``exp(A)`` by scaling and squaring with an 18-term Taylor polynomial (Horner): for
    the small exponents of a Magnus step it is exact to rounding, and here it is far
    quicker than ``scipy.linalg.expm``, whose Pade set-up dominates at this size."""
    nrm = float(np.max(np.sum(np.abs(A), axis=0))) if A.size else 0.0
    if not math.isfinite(nrm):
        return np.full_like(A, np.nan)
    sq = max(0, math.ceil(math.log2(nrm / 0.25))) if nrm > 0.25 else 0
    X = A / 2.0 ** sq
    eye = np.eye(len(A))
    E = eye + X / 18.0
    for k in range(17, 0, -1):
        E = eye + (X @ E) / k
    for _ in range(sq):
        E = E @ E
    return E


_BLAS: ThreadpoolController | None = None


def one_blas_thread():
    """A context in which BLAS runs on one thread.  The margins' matrices are 20-30 wide:
    a second BLAS thread only costs, and on a loaded 2-core machine the stacked products ran
    3-4x slower with it (measured beside the single-threaded run).  The controller is made
    once: a fresh ``threadpool_limits`` scans the loaded libraries each time (~2 ms)."""
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


def expm_stack(X: np.ndarray) -> np.ndarray:
    """``exp`` of each matrix of a stack ``(N, n, n)``: SciPy's batched Al-Mohy & Higham
    (each slice its own Pade degree and scaling, in compiled code), which for the thousands
    of sub-step exponents of a stiff monodromy is several times quicker than a loop of
    :func:`expm_taylor` (agreement ~1e-14).  A slice with a non-finite entry gives NaN."""
    out = np.full(X.shape, np.nan)
    ok = np.all(np.isfinite(X), axis=(1, 2))
    if np.any(ok):
        with np.errstate(all="ignore"):  # an unstable loop's exponential overflows: inf
            out[ok] = expm(X[ok])
    return out


def ordered_product(E: np.ndarray, P: np.ndarray | None = None) -> np.ndarray:
    """``E[N-1] @ ... @ E[0] @ P``: the transition over a stack of consecutive steps."""
    P = np.eye(E.shape[1]) if P is None else P
    with np.errstate(all="ignore"):  # an unstable product overflows to inf: radius() says so
        for e in E:
            P = e @ P
    return P


def magnus(jac, t0: float, t1: float, steps: int, n: int,
           scale: np.ndarray | None = None) -> np.ndarray:
    """The transition matrix of ``Phi' = jac(t) Phi`` from t0 to t1: sixth-order Magnus
    (Blanes, Casas & Ros 2000; three Gauss-Legendre points per step).

    ``scale`` (the state's units) balances each step's exponent as ``D^-1 Omega D`` before
    ``expm``: with omega^2 in the 1e5 and tilts in the 1e-1 the raw norm would cost
    ``expm`` a dozen extra squarings, and the result is the same matrix."""
    h = (t1 - t0) / steps
    Phi = np.eye(n)
    d = np.ones(n) if scale is None else np.asarray(scale, dtype=float)
    for k in range(steps):
        t = t0 + k * h
        A1, A2, A3 = ((jac(t + c * h) * d[None, :]) / d[:, None] for c in GAUSS)
        Phi = expm_taylor(magnus_omega(h, A1, A2, A3)) @ Phi
    return (Phi * d[:, None]) / d[None, :]


def magnus_omega(h: float, A1: np.ndarray, A2: np.ndarray, A3: np.ndarray) -> np.ndarray:
    """The sixth-order Magnus exponent of one step h from the Jacobians at its three Gauss
    points (the step's propagator is expm of it).  Stacks ``(N, n, n)`` work the same, with
    ``h`` a scalar or an ``(N, 1, 1)`` array of their step lengths."""
    s15 = math.sqrt(15.0)
    a1 = h * A2
    a2 = (s15 * h / 3.0) * (A3 - A1)
    a3 = (10.0 * h / 3.0) * (A3 - 2.0 * A2 + A1)
    C1 = a1 @ a2 - a2 @ a1
    X = 2.0 * a3 + C1
    C2 = -(a1 @ X - X @ a1) / 60.0
    Y = -20.0 * a1 - a3 + C1
    Z = a2 + C2
    return a1 + a3 / 12.0 + (Y @ Z - Z @ Y) / 240.0
