"""Region of attraction: the largest LMI ellipsoid of a saturated model (cvxpy).

The ellipsoid ``x' W^-1 x <= 1`` of largest volume that satisfies the generalised sector
condition ``psi(Kx)' T (psi(Kx) - G x) <= 0`` for ``|(K - G) x| <= 1`` (Tarbouriech, Garcia,
Gomes da Silva, Queinnec, *Stability and Stabilization of Linear Systems with Saturating
Actuators*, 2011, Prop. 3.5; Hu & Lin 2001), with ``Y = G W`` and ``S = T^-1``::

    [[A_cl W + W A_cl',  B S - Y'], [S B' - Y, -2 S]] < 0,   A_cl = A + B K
    [[W, (K_i W - Y_i)'], [K_i W - Y_i, 1]] >= 0   for each channel i

A symmetric saturation model is used for the one-sided clip: its sector condition holds
wherever the symmetric one does, so the certificate is valid (and conservative) *for the
model*; whether the model is the loop is :mod:`tiltalloc.analysis.verify`'s question.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from .satmodel import SaturatedModel

__all__ = ["roa_ellipsoid", "sample_in_ellipsoid", "lyapunov_ellipsoid"]


def roa_ellipsoid(model: SaturatedModel, margin: float = 1e-6,
                  limits: Sequence[tuple[np.ndarray, float]] = ()) -> dict[str, Any]:
    """Largest-volume ellipsoid certified by the generalised sector condition (cvxpy).

    With no saturating channel it is the largest invariant ellipsoid of the linear loop
    (``A_cl W + W A_cl' < 0``: a Lyapunov level set).  Each state limit ``|E x| <= r`` --
    the model's own and those in ``limits`` -- adds ``E W E' <= r^2 I`` (a disc for two rows,
    a slab for one).  The LMIs are solved in coordinates scaled so that K (or, where K does
    not reach a coordinate, the limits) has entries of order one, for the solver's sake; a
    coordinate neither reaches keeps its natural unit.

    Returns
    -------
    dict
        ``status``, ``solver``, ``W`` (``x' W^-1 x <= 1``), ``semi_axes``, ``log_det``;
        with channels the sector matrix ``G`` and ``S = T^-1`` (``S`` diagonal, as the
        vector ``S``); the LMIs re-checked on the returned numbers, in the scaled
        coordinates (``lmi1_max_eig < 0``, ``lmi2_min_eig >= 0``).
    """
    import cvxpy as cp  # deferred: cvxpy is slow to import; only the LMI needs it

    n, m = model.B.shape
    lims = ([(np.atleast_2d(model.E), float(model.r))] if model.E is not None else []) + [
        (np.atleast_2d(np.asarray(E, dtype=float)), float(r)) for E, r in limits]
    if m == 0 and not lims:
        return {"status": "unbounded: no saturation and no state limit", "W": None}
    # diagonal scaling x = D z: the raw states span m .. m/s^4 and the level 1e2 .. 1e4
    g = np.max(np.abs(model.K), axis=0) if m else np.zeros(n)
    if lims:
        g = np.where(g > 0, g, np.max(np.vstack([np.abs(E / r) for E, r in lims]), axis=0))
    d = np.where(g > 0, 1.0 / np.where(g > 0, g, 1.0), 1.0)
    D, Di = np.diag(d), np.diag(1.0 / d)
    Acl = Di @ model.A_cl @ D
    B = Di @ model.B
    K = model.K @ D
    Wv = cp.Variable((n, n), symmetric=True)
    cons = []
    if m:
        Y = cp.Variable((m, n))
        s = cp.Variable(m)
        Sd = cp.diag(s)
        M1 = cp.bmat([[Acl @ Wv + Wv @ Acl.T, B @ Sd - Y.T], [Sd @ B.T - Y, -2 * Sd]])
        cons += [0.5 * (M1 + M1.T) << -margin * np.eye(n + m), s >= margin]
        for i in range(m):
            r = cp.reshape(K[i] @ Wv - Y[i], (1, n), order="C")
            M2 = cp.bmat([[Wv, r.T], [r, np.ones((1, 1))]])
            cons.append(0.5 * (M2 + M2.T) >> 0)
    else:
        M1 = Acl @ Wv + Wv @ Acl.T
        cons += [0.5 * (M1 + M1.T) << -margin * np.eye(n), Wv >> margin * np.eye(n)]
    for E, r in lims:
        Es = E @ D
        M3 = Es @ Wv @ Es.T
        cons.append(0.5 * (M3 + M3.T) << r ** 2 * np.eye(Es.shape[0]))
    prob = cp.Problem(cp.Maximize(cp.log_det(Wv)), cons)
    status, solver = _solve(prob)
    if Wv.value is None:
        return {"status": status, "W": None}
    Wz = 0.5 * (Wv.value + Wv.value.T)
    out: dict[str, Any] = {"status": status, "solver": solver}
    # check the LMIs on the returned numbers (solvers work to a tolerance)
    if m:
        Sm = np.diag(s.value)
        M1v = np.block([[Acl @ Wz + Wz @ Acl.T, B @ Sm - Y.value.T],
                        [Sm @ B.T - Y.value, -2 * Sm]])
        out["lmi1_max_eig"] = float(np.max(np.linalg.eigvalsh(0.5 * (M1v + M1v.T))))
        out["lmi2_min_eig"] = min(float(np.min(np.linalg.eigvalsh(np.block(
            [[Wz, (K[i] @ Wz - Y.value[i])[:, None]],
             [(K[i] @ Wz - Y.value[i])[None, :], np.ones((1, 1))]])))) for i in range(m))
        out["G"] = (Y.value @ np.linalg.inv(Wz)) @ Di
        out["S"] = np.asarray(s.value, dtype=float)
    else:
        out["lmi1_max_eig"] = float(np.max(np.linalg.eigvalsh(Acl @ Wz + Wz @ Acl.T)))
    Wm = D @ Wz @ D
    out["W"] = Wm
    out["semi_axes"] = np.sqrt(np.maximum(np.linalg.eigvalsh(Wm), 0.0))
    out["log_det"] = float(np.linalg.slogdet(Wm)[1])
    # the largest position and velocity errors inside the ellipsoid (its projections)
    out["max_position_error"] = float(np.sqrt(np.max(np.linalg.eigvalsh(Wm[:2, :2]))))
    out["max_velocity_error"] = float(np.sqrt(np.max(np.linalg.eigvalsh(Wm[2:4, 2:4]))))
    return out


def _solve(prob) -> tuple[str, str | None]:
    """Solve with Clarabel, then SCS unless Clarabel was optimal; (status, solver).

    An ``optimal_inaccurate`` answer is kept (its variables restored) unless a later solver
    does better: the caller re-checks the LMIs on the numbers, whatever the status says.
    """
    import cvxpy as cp  # deferred: cvxpy is slow to import; only the LMI needs it

    status, used, kept = "not solved", None, None
    for solver in ("CLARABEL", "SCS"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=solver)
        except (cp.error.SolverError, ValueError):
            continue
        if prob.status == "optimal":
            return prob.status, solver
        if prob.status == "optimal_inaccurate" and kept is None:
            kept = (solver, [v.value for v in prob.variables()])
        status, used = prob.status, solver
    if kept is not None:
        used, values = kept
        for v, x in zip(prob.variables(), values, strict=True):
            v.value = x
        status = "optimal_inaccurate"
    return status, used


def sample_in_ellipsoid(W: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    d = W.shape[0]
    z = rng.standard_normal((n, d))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    r = rng.random(n) ** (1.0 / d)
    Lc = np.linalg.cholesky(W)
    return (z * r[:, None]) @ Lc.T


def lyapunov_ellipsoid(A: np.ndarray, rows: np.ndarray, radii: np.ndarray,
                       margin: float = 1e-6) -> dict[str, Any]:
    """Largest-volume ellipsoid ``x' W^-1 x <= 1`` with ``A W + W A' < 0`` (a Lyapunov
    level set of the linear loop ``x' = A x``, so invariant for it) inside the slab
    ``|rows_i x| <= radii_i`` of each constraint: :func:`roa_ellipsoid` with no channel."""
    n = A.shape[0]
    model = SaturatedModel(A, np.zeros((n, 0)), np.zeros((0, n)), np.zeros(0), np.zeros(0),
                           np.zeros(0), tuple(f"x{i}" for i in range(n)), (), False,
                           "linear loop")
    out = roa_ellipsoid(model, margin, [(np.atleast_2d(r), float(q))
                                        for r, q in zip(rows, radii, strict=True)])
    if out.get("W") is not None:
        out["lyapunov_max_eig"] = out["lmi1_max_eig"]
    return out
