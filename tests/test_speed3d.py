"""The 3-D stage's shortcuts for speed, held to their definitions: its minimum-norm solve
(:mod:`tiltalloc.alloc.tilt3d.minnorm6`, in place of the general pivoted QR) and the tilts'
cos and sin by angle addition (:func:`tiltalloc.alloc.tilt3d.model.rotor_directions`).

For the solve the reference is the exact minimum-norm solution of the double-precision J
and r, ``J^T (J J^T)^-1 r`` in rational arithmetic (``fractions``), so it carries no rounding
of its own; J comes from the test suite's own model (``tests/reference3d.py``), not the
kernel.  A backward-stable solve of a J with condition number kappa can be off by about
kappa eps relative (numpy's ``pinv``, an SVD, is: up to ~4e-10 here), so that is the bound.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import reference3d as REF  # tests/ is on sys.path (pytest rootdir import)

from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.alloc.tilt3d import minnorm6 as MN
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d.geometry import geometry_from_section

EPS = np.finfo(float).eps


def _exact_min_norm(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """J^T (J J^T)^-1 r, exactly (Gauss-Jordan in fractions), rounded once at the end."""
    Jf = [[Fraction(x) for x in row] for row in J]
    m, n = J.shape
    A = [[sum(Jf[i][k] * Jf[j][k] for k in range(n)) for j in range(m)] + [Fraction(r[i])]
         for i in range(m)]
    for c in range(m):
        p = next(i for i in range(c, m) if A[i][c] != 0)
        A[c], A[p] = A[p], A[c]
        for i in range(m):
            if i != c and A[i][c] != 0:
                f = A[i][c] / A[c][c]
                A[i] = [a - f * b for a, b in zip(A[i], A[c], strict=True)]
    z = [A[i][m] / A[i][i] for i in range(m)]
    return np.array([float(sum(Jf[i][k] * z[i] for i in range(m))) for k in range(n)])


def _tilt_rotor_j(rng, tilt_scale=1.0, hover=False) -> np.ndarray:
    geom = REF.tiltrotor()
    if hover:
        R, wB = np.eye(3), np.zeros(3)
        w, al = REF.hover_w(geom), np.zeros(4)
    else:
        q = rng.normal(size=4)
        R = REF.quat_to_R(q / np.linalg.norm(q))
        wB = rng.normal(size=3)
        w = REF.hover_w(geom) * rng.uniform(0.3, 2.0, 4)
        al = rng.uniform(-1.2, 1.2, 4) * tilt_scale
    return REF.affine(geom, R, wB, w, al)[1]


def _rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_min_norm_of_tilt_rotor_states_is_the_exact_one_to_kappa_eps():
    """Hover (kappa ~2e6), random states and near-zero tilts: proved full rank, and within
    kappa eps of the exact minimum-norm solution; numpy's lstsq (an SVD) is held to the same
    bound, to show the bound is what double precision gives, not a loose one."""
    rng = np.random.default_rng(21)
    worst = 0.0
    for k in range(40):
        J = _tilt_rotor_j(rng, tilt_scale=1e-3 if k % 4 == 3 else 1.0, hover=k == 0)
        r = rng.normal(size=6) * np.r_[np.ones(3), 10 * np.ones(3)]
        kappa = np.linalg.cond(J)
        ok, u = MN.solve(J, r)
        assert ok
        exact = _exact_min_norm(J, r)
        err = _rel(u, exact)
        assert err <= kappa * EPS, (k, err, kappa)
        assert _rel(np.linalg.lstsq(J, r, rcond=None)[0], exact) <= kappa * EPS
        worst = max(worst, err / (kappa * EPS))
    assert worst > 0.0  # the solve is not the reference itself


def test_weighted_min_norm_matches_the_exact_weighted_one():
    """wpinv: u = W^-1 (J W^-1)^+ r, the scenarios' weights (1 / w_hover on w', 1 on tilt)."""
    rng = np.random.default_rng(5)
    wu = np.r_[np.full(4, 1.0 / REF.hover_w(REF.tiltrotor())[0]), np.ones(4)]
    for _ in range(10):
        J = _tilt_rotor_j(rng)
        r = rng.normal(size=6)
        ok, u = MN.solve(J, r, weights=wu)
        assert ok
        exact = _exact_min_norm(J / wu, r) / wu
        assert _rel(u, exact) <= np.linalg.cond(J / wu) * EPS
        np.testing.assert_allclose(J @ u, r, atol=1e-9 * np.abs(r).max())


@pytest.mark.parametrize("delta", [1e-3, 1e-6, 1e-9, 1e-12, 1e-15, 0.0])
def test_near_singular_j_is_proved_or_declined_never_wrong(delta):
    """A tilt-rotor J whose last row is a combination of the others plus delta: where the
    factor proves full rank, sigma_min / sigma_max really is above the tolerance and u is
    the exact minimum-norm solution to kappa eps; where it does not, it declines (the stage
    then hands J to the general solver and its SVD)."""
    rng = np.random.default_rng(int(1e3 * delta) + 7)
    tol = 1e-10
    for _ in range(8):
        J = _tilt_rotor_j(rng)
        J[5] = rng.normal(size=5) @ J[:5] + delta * np.abs(J).max() * rng.normal(size=8)
        r = rng.normal(size=6)
        ok, u = MN.solve(J, r, tol=tol)
        sv = np.linalg.svd(J, compute_uv=False)
        if ok:
            assert sv[-1] / sv[0] > tol
            assert _rel(u, _exact_min_norm(J, r)) <= sv[0] / sv[-1] * EPS
        if delta <= 1e-12:
            assert not ok, sv[-1] / sv[0]  # below the tolerance: never called full rank


def test_non_finite_or_short_problems_are_declined():
    J = _tilt_rotor_j(np.random.default_rng(1))
    r = np.ones(6)
    for bad in (np.nan, np.inf):
        Jb = J.copy()
        Jb[2, 3] = bad
        assert not MN.solve(Jb, r)[0]
        rb = r.copy()
        rb[4] = bad
        assert not MN.solve(J, rb)[0]
    assert not MN.solve(J[:, :5], r)[0]  # n < 6: no full row rank


def test_tilt_directions_by_angle_addition_match_the_reference_model():
    """The stage takes cos and sin of a tilt within 1e-3 of the last one it computed by the
    angle-addition formula (:func:`.model.rotor_directions`): J at tilts that close to the
    remembered one (a fresh D remembers alpha = 0), and then at a state near the first one
    reusing that D, equals the reference model's to 1e-12 of each row's scale."""
    sc = load_scenario("tiltrotor")
    d = sc.data
    P = M.pack(geometry_from_section(d["vehicle"]), d["controller"], d["limits"])
    geom = REF.tiltrotor()
    rng = np.random.default_rng(11)
    R3, D, FT = np.zeros((3, 3)), M.work_d(), np.zeros(6)
    B, A = np.zeros((6, 24)), np.zeros(6)
    s = M.hover_state(geometry_from_section(d["vehicle"]))
    for k in range(12):
        if k % 4 == 0:
            s[M.S_W + 4:] = rng.uniform(-0.9, 0.9, 4)  # far: cos and sin called, remembered
        else:
            s[M.S_W + 4:] += rng.uniform(-9e-4, 9e-4, 4) / 3  # near: by angle addition
        q = rng.normal(size=4)
        s[M.S_Q:M.S_Q + 4] = q / np.linalg.norm(q)
        s[M.S_WB:M.S_WB + 3] = rng.normal(size=3)
        n = M._affine_py(P, s, R3, D, FT, B, A)
        J_ref = REF.affine(geom, REF.quat_to_R(s[M.S_Q:M.S_Q + 4]), s[M.S_WB:M.S_WB + 3],
                           s[M.S_W:M.S_W + 4], s[M.S_W + 4:])[1]
        scale = np.abs(J_ref).max(axis=1, keepdims=True)
        np.testing.assert_allclose(B[:, :n] / scale, J_ref / scale, rtol=0, atol=1e-12)
    # the last three states took the angle-addition path: D still remembers the k = 8 tilts
    gap = np.abs(s[M.S_W + 4:] - D[:4, M.D_ALPHA])
    assert np.all((gap > 0.0) & (gap < 1e-3)), gap
