"""Region of attraction: the largest LMI ellipsoid of a saturated model (cvxpy).

The ellipsoid ``x' W^-1 x <= 1`` of largest volume that satisfies the generalised sector
condition ``psi(Kx)' T (psi(Kx) - G x) <= 0`` for ``|(K - G) x| <= 1`` (Tarbouriech, Garcia,
Gomes da Silva, Queinnec, *Stability and Stabilization of Linear Systems with Saturating
Actuators*, 2011, Prop. 3.5; Hu & Lin 2001), with ``Y = G W`` and ``S = T^-1``::

    [[A_cl W + W A_cl',  B S - Y'], [S B' - Y, -2 S]] < 0,   A_cl = A + B K
    [[W, (K_i W - Y_i)'], [K_i W - Y_i, 1]] >= 0   for each channel i

A symmetric saturation model is used for the one-sided clip: its sector condition holds
wherever the symmetric one does, so the certificate is valid (and conservative) *for the
model*; whether the model is the loop is :mod:`analysis.verify`'s question.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .satmodel import SaturatedModel

__all__ = ["roa_ellipsoid", "sample_in_ellipsoid", "lyapunov_ellipsoid"]


def roa_ellipsoid(model: SaturatedModel, margin: float = 1e-6) -> dict[str, Any]:
    """Largest-volume ellipsoid certified by the generalised sector condition (cvxpy).

    With no saturating channel it is the largest invariant ellipsoid of the linear loop;
    a state constraint ``|E x| <= r`` adds ``E W E' <= r^2 I``.  The LMIs are solved in
    coordinates scaled so that K (or A) has entries of order one, for the solver's sake.
    """
    import cvxpy as cp

    n, m = model.B.shape
    # diagonal scaling x = D z: the raw states span m .. m/s^4 and the level 1e2 .. 1e4
    if m:
        d = 1.0 / np.maximum(np.max(np.abs(model.K), axis=0), 1e-12)
    else:
        d = np.ones(n)
        if model.E is not None:
            d = np.where(np.any(model.E != 0, axis=0), model.r, 1.0)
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
    if model.E is not None:
        Es = model.E @ D
        M3 = Es @ Wv @ Es.T
        cons.append(0.5 * (M3 + M3.T) << model.r ** 2 * np.eye(Es.shape[0]))
    if m == 0 and model.E is None:
        return {"status": "unbounded: no saturation and no state limit", "W": None}
    prob = cp.Problem(cp.Maximize(cp.log_det(Wv)), cons)
    status = "not solved"
    import warnings

    for solver in ("CLARABEL", "SCS"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=solver)
            status = prob.status
        except (cp.error.SolverError, ValueError):
            continue
        if status == "optimal":
            break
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
    ``|rows_i x| <= radii_i`` of each constraint (cvxpy, scaled coordinates)."""
    import warnings

    import cvxpy as cp

    n = A.shape[0]
    g = np.max(np.abs(rows / radii[:, None]), axis=0)
    d = np.where(g > 0, 1.0 / np.where(g > 0, g, 1.0), 1.0)  # unconstrained: natural units
    D, Di = np.diag(d), np.diag(1.0 / d)
    As = Di @ A @ D
    Rs = rows @ D
    Wv = cp.Variable((n, n), symmetric=True)
    M = As @ Wv + Wv @ As.T
    cons = [0.5 * (M + M.T) << -margin * np.eye(n), Wv >> margin * np.eye(n)]
    for i in range(len(radii)):
        cons.append(Rs[i] @ Wv @ Rs[i] <= float(radii[i]) ** 2)
    prob = cp.Problem(cp.Maximize(cp.log_det(Wv)), cons)
    status, solver = "not solved", None
    for solver in ("CLARABEL", "SCS"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=solver)
            status = prob.status
        except (cp.error.SolverError, ValueError):
            continue
        if status == "optimal":
            break
    if Wv.value is None:
        return {"status": status, "W": None}
    Wz = 0.5 * (Wv.value + Wv.value.T)
    W = D @ Wz @ D
    return {"status": status, "solver": solver, "W": W,
            "lyapunov_max_eig": float(np.max(np.linalg.eigvalsh(
                0.5 * (As @ Wz + Wz @ As.T + (As @ Wz + Wz @ As.T).T)))),
            "semi_axes": np.sqrt(np.maximum(np.linalg.eigvalsh(W), 0.0))}
