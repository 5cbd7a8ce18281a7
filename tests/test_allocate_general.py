"""Allocation on any m x n problem (issue 20): the general kernels and the standalone API.

References are independent of the kernels: numpy's pinv/lstsq formulas for the unbounded
methods, and for the bounded ones an exact KKT check written here (the free inputs solved
again by numpy's lstsq with the others held where the solver left them; feasibility; the
signs of the multipliers), plus daqp (through qpsolvers, not through the toolkit) on the
objective.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tiltalloc
from tiltalloc.alloc.allocators import AllocationProblem, make_allocator
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.status import Status

ROOT = Path(__file__).resolve().parents[1]
#: the same examples on every run, CI's included: CI starts from a fresh clone without an
#: example database, so each run drew new ones, and a rare failing example (the corner pins
#: below) failed one run in several.  TILTALLOC_HYPOTHESIS_EXPLORE=1 draws new examples (and
#: keeps the failing ones in .hypothesis/) to hunt for more.
DERANDOMIZE = not os.environ.get("TILTALLOC_HYPOTHESIS_EXPLORE")
SETTINGS = settings(max_examples=40, deadline=None, derandomize=DERANDOMIZE,
                    suppress_health_check=[HealthCheck.too_slow])


# --- random problems ---------------------------------------------------------------------

@st.composite
def problems(draw, bounded=True):
    m = draw(st.integers(1, 8))
    n = draw(st.integers(m, 16))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.uniform(-2, 2)
    if draw(st.booleans()):  # rank-deficient
        r = int(rng.integers(0, m)) if m > 1 else 0
        B = scale * rng.normal(size=(m, r)) @ rng.normal(size=(r, n))
    else:
        B = scale * rng.normal(size=(m, n))
    nu = scale * rng.normal(size=m) * 3
    wu = rng.uniform(0.2, 5.0, n) if draw(st.booleans()) else np.ones(n)
    wv = rng.uniform(0.2, 5.0, m) if draw(st.booleans()) else np.ones(m)
    eps = float(draw(st.sampled_from([1e-6, 1e-4, 1e-2, 1.0])))
    up = rng.normal(size=n) if draw(st.booleans()) else None
    lo = -rng.uniform(0.0, 2.0, n)
    hi = rng.uniform(0.0, 2.0, n)
    kind = rng.integers(0, 4, n)            # 0 box, 1 lo = hi, 2 no lower, 3 no upper
    lo[kind == 1] = hi[kind == 1]
    lo[kind == 2] = -np.inf
    hi[kind == 3] = np.inf
    if not bounded:
        lo[:], hi[:] = -np.inf, np.inf
    return dict(B=B, nu=nu, lo=lo, hi=hi, weights=wu, output_weights=wv, epsilon=eps,
                u_pref=up)


def lsq_form(p):
    """A = [W_v B; sqrt(eps) W_u], b = [W_v nu; sqrt(eps) W_u u_p] (numpy)."""
    B, n = p["B"], p["B"].shape[1]
    up = np.zeros(n) if p["u_pref"] is None else p["u_pref"]
    r = np.sqrt(p["epsilon"]) * p["weights"]
    A = np.vstack([p["output_weights"][:, None] * B, np.diag(r)])
    b = np.concatenate([p["output_weights"] * p["nu"], r * up])
    return A, b


def assert_kkt(p, u, rtol=1e-8):
    """u is the exact optimum: feasible; the free inputs are numpy's least-squares solution
    with the rest held; the multipliers of the inputs at a bound have the right sign."""
    A, b = lsq_form(p)
    lo, hi = p["lo"], p["hi"]
    assert np.all(lo <= u) and np.all(u <= hi)
    tol = 1e-11 * (1 + np.abs(u))
    at_lo = (np.abs(u - lo) <= tol) & (lo < hi)
    at_hi = (np.abs(u - hi) <= tol) & (lo < hi)
    fixed = at_lo | at_hi | (lo == hi)
    free = ~fixed
    if free.any():
        rhs = b - A[:, fixed] @ u[fixed]
        ref = np.linalg.lstsq(A[:, free], rhs, rcond=None)[0]
        assert np.abs(ref - u[free]).max() <= lsq_tolerance(A[:, free], ref, rhs, rtol)
    g = A.T @ (A @ u - b)                        # half the gradient
    gs = 1e-9 * np.linalg.norm(A, axis=0) * (np.linalg.norm(A @ u) + np.linalg.norm(b))
    assert np.all(g[at_lo] >= -gs[at_lo]), "wrong-signed multiplier at a lower bound"
    assert np.all(g[at_hi] <= gs[at_hi]), "wrong-signed multiplier at an upper bound"


def lsq_tolerance(A, x, rhs, rtol=1e-8):
    """What least squares can resolve: ``rtol`` relative, or the perturbation bound
    eps (kappa |x| + kappa^2 |r| / |A|) where the problem is worse conditioned than that
    (a large residual on a rank-deficient B with a small eps)."""
    s = np.linalg.svd(A, compute_uv=False)
    kappa = s[0] / s[-1]
    res = np.linalg.norm(A @ x - rhs)
    bound = 2.2e-16 * (kappa * np.linalg.norm(x) + kappa**2 * res / s[0])
    return max(rtol * (1.0 + np.abs(x).max()), 100 * bound)


def objective(p, u):
    A, b = lsq_form(p)
    return float(np.sum((A @ u - b) ** 2))


def daqp_reference(p):
    import qpsolvers

    A, b = lsq_form(p)
    lo, hi = p["lo"], p["hi"]
    rows, h = [], []
    for i in range(len(lo)):
        if np.isfinite(lo[i]):
            rows.append(-np.eye(len(lo))[i])
            h.append(-lo[i])
        if np.isfinite(hi[i]):
            rows.append(np.eye(len(lo))[i])
            h.append(hi[i])
    G = np.array(rows) if rows else None
    hh = np.array(h) if rows else None
    return qpsolvers.solve_qp(2 * A.T @ A, -2 * A.T @ b, G, hh, solver="daqp",
                              primal_tol=1e-12, dual_tol=1e-12)


# --- bounded methods: exact ----------------------------------------------------------------

@SETTINGS
@given(problems())
def test_qp_is_the_exact_optimum(p):
    res = tiltalloc.allocate(**p, method="qp")
    assert res.status in (Status.OK, Status.AT_BOUND)
    assert_kkt(p, res.u)
    ref = daqp_reference(p)
    if ref is not None:  # daqp works on the normal equations: compare the objective
        f, fr = objective(p, res.u), objective(p, ref)
        assert f <= fr * (1 + 1e-9) + 1e-12
    # the working set says where the solution is
    lo, hi = p["lo"], p["hi"]
    ws = res.working_set
    assert np.all(res.u[ws == 1] == hi[ws == 1]) and np.all(res.u[ws == -1] == lo[ws == -1])
    # warm start from the final working set and u: the same point at once
    again = tiltalloc.allocate(**p, method="qp", u0=res.u, working_set=ws)
    assert again.iterations == 1
    np.testing.assert_array_equal(again.working_set, ws)
    assert_kkt(p, again.u)


@SETTINGS
@given(problems(), st.data())
def test_gait_pins_by_index_and_solves_the_rest_exactly(p, data):
    n = p["B"].shape[1]
    k = data.draw(st.integers(1, n))
    pin = data.draw(st.permutations(range(n)))[:k]
    vals = np.random.default_rng(k).normal(size=k) * 3
    res = tiltalloc.allocate(**p, method="gait", pin=pin, pin_values=vals)
    assert np.all(res.u[pin] == vals)
    q = dict(p)
    q["lo"], q["hi"] = p["lo"].copy(), p["hi"].copy()
    q["lo"][pin] = q["hi"][pin] = vals
    assert_kkt(q, res.u)


@settings(max_examples=25, deadline=None, derandomize=DERANDOMIZE)
@given(problems(bounded=False))
def test_gait_matrix_pins_are_the_exact_equality_constrained_optimum(p):
    n = p["B"].shape[1]
    rng = np.random.default_rng(n)
    k = int(rng.integers(1, n + 1))
    C = rng.normal(size=(k, n))
    d = rng.normal(size=k)
    res = tiltalloc.allocate(**p, method="gait", pin=C, pin_values=d)
    A, b = lsq_form(p)
    assert np.abs(C @ res.u - d).max() <= 1e-9 * (1 + np.abs(d).max()) * np.abs(C).max() * n
    # min ||A u - b|| s.t. C u = d by scipy/numpy: u = C^+ d + N z, N = null(C), z by lstsq
    from scipy.linalg import null_space

    uc = np.linalg.lstsq(C, d, rcond=None)[0]
    N = null_space(C)
    if N.shape[1] == 0:
        np.testing.assert_allclose(res.u, uc, atol=1e-9 * (1 + np.abs(uc).max()))
        return
    rhs = b - A @ uc
    z = np.linalg.lstsq(A @ N, rhs, rcond=None)[0]
    ref = uc + N @ z
    assert np.abs(res.u - ref).max() <= lsq_tolerance(A @ N, z, rhs)
    # and the KKT condition: the gradient is orthogonal to null(C)
    g = A.T @ (A @ res.u - b)
    assert np.abs(N.T @ g).max() <= 1e-8 * (1 + np.abs(A.T @ b).max())


def test_matrix_pins_on_a_heavily_weighted_input_converge():
    """Found by the test above: the pin's only free input has a large column of B and a small
    coefficient in C, so at the first penalty each step of the multipliers removed only a
    third of the violation (60 steps left it at 2e-12, above the stop test)."""
    p = {"B": np.array([[32.65875768, 6.03675921, 44.0464609]]),
         "nu": np.array([-17.91789854]),
         "lo": np.array([0.68968612, -1.68002168, -0.53820589]),
         "hi": np.array([0.68968612, 0.4379401, np.inf]),
         "weights": np.ones(3), "output_weights": np.ones(1), "epsilon": 1e-06,
         "u_pref": np.array([-1.39392842, -1.54813209, -1.21405804])}
    rng = np.random.default_rng(34659)
    C = rng.normal(size=(1, 3))
    check_matrix_pins_with_bounds(p, C, C @ np.clip(rng.normal(size=3), p["lo"], p["hi"]))


def check_matrix_pins_with_bounds(p, C, d):
    """gait with the pins C u = d (feasible) and the bounds of p: feasible, the pins met, the
    free inputs numpy's equality-constrained least squares, the box multipliers' signs."""
    k = C.shape[0]
    res = tiltalloc.allocate(**p, method="gait", pin=C, pin_values=d)
    assert res.status in (Status.OK, Status.AT_BOUND), res.message
    u = res.u
    lo, hi = p["lo"], p["hi"]
    assert np.all(lo <= u) and np.all(u <= hi)
    assert np.abs(C @ u - d).max() <= 1e-10 * (1 + np.abs(d).max() + np.abs(C).max()
                                                * np.abs(u).max())
    A, b = lsq_form(p)
    tol = 1e-11 * (1 + np.abs(u))
    at_lo = (np.abs(u - lo) <= tol) & (lo < hi)
    at_hi = (np.abs(u - hi) <= tol) & (lo < hi)
    fixed = at_lo | at_hi | (lo == hi)
    F = ~fixed
    nf = int(F.sum())
    if nf == 0 or np.linalg.matrix_rank(C[:, F]) < k:
        return res  # the pins alone fix the free inputs: nothing left to optimise
    # the equality-constrained least squares on the free inputs, by numpy (KKT system)
    AF, CF = A[:, F], C[:, F]
    r = b - A[:, fixed] @ u[fixed]
    K = np.block([[2 * AF.T @ AF, CF.T], [CF, np.zeros((k, k))]])
    sol = np.linalg.solve(K, np.concatenate([2 * AF.T @ r, d - C[:, fixed] @ u[fixed]]))
    zF, mu = sol[:nf], sol[nf:]
    scale = 1 + np.abs(zF).max()
    assert np.abs(zF - u[F]).max() <= 1e-7 * scale * max(1.0, np.linalg.cond(K) * 1e-9)
    grad = 2 * A.T @ (A @ u - b) + C.T @ mu
    gs = 1e-7 * (1 + np.abs(2 * A.T @ b).max() + np.abs(C.T @ mu).max())
    assert np.all(grad[at_lo] >= -gs) and np.all(grad[at_hi] <= gs)
    return res


@settings(max_examples=30, deadline=None, derandomize=DERANDOMIZE)
@given(problems(), st.data())
def test_gait_matrix_pins_with_bounds_meet_the_kkt_conditions(p, data):
    n = p["B"].shape[1]
    if n < 3:
        return
    k = data.draw(st.integers(1, 2))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    C = rng.normal(size=(k, n))
    d = C @ np.clip(rng.normal(size=n), p["lo"], p["hi"])      # feasible pins
    check_matrix_pins_with_bounds(p, C, d)


#: hypothesis's falsifying example of the test above (draws k = 1, seed 2277): u1, u3, u4
#: have lo = hi, and the clipped draw put u0 and u2 at hi, where C u is least over the box
CORNER = dict(
    B=np.array([[-21.928450327271776, 7.429315568421246, 34.95513715820727,
                 -22.93721700187418, -11.32618972787633],
                [0.6185339931517652, -11.295420228831214, -2.7187610535705784,
                 12.451774809681899, 2.7937856485899455],
                [-1.487003633653788, -21.4913327688291, -1.0676012186639305,
                 21.86611343306543, 4.141154575339738],
                [-34.23299100672653, -20.70204173505265, 49.520547003013746,
                 -1.4130071028235034, -10.472343812627711],
                [20.31301927902942, -11.527737533792385, -33.10620657115629,
                 26.1944766956583, 11.52871178875362]]),
    nu=np.array([-76.74141309445302, -97.9812017318732, 93.47140225549668,
                 -87.32598102061691, 20.891568948683986]),
    lo=np.array([-1.4331805427401818, 1.5532780597150457, -1.0121255508952307,
                 0.31726131244978695, 1.5400669016501067]),
    hi=np.array([0.25670428889032637, 1.5532780597150457, 0.20559206861331014,
                 0.31726131244978695, 1.5400669016501067]),
    weights=np.ones(5), output_weights=np.ones(5), epsilon=1e-6,
    u_pref=np.array([0.16351615658108434, 0.4234924635885109, 1.7830413370474982,
                     -0.08658351563066026, -0.013639100827518043]))


def corner_pins():
    rng = np.random.default_rng(2277)
    C = rng.normal(size=(1, 5))
    return C, C @ np.clip(rng.normal(size=5), CORNER["lo"], CORNER["hi"])


def test_gait_matrix_pins_met_only_at_a_corner_of_the_box():
    """The pins of CORNER are feasible at one point only, the corner u = hi; the method of
    multipliers with a fixed penalty cut |C u - d| by only 0.72 a step there (u2, the free
    input, moves C u by 0.09 where |C| = 2.2) and fell back after its 60 steps."""
    from scipy.optimize import linprog

    C, d = corner_pins()
    bounds = list(zip(CORNER["lo"], CORNER["hi"], strict=True))
    # the cause, by scipy's LP: u0 and u2 (the others have lo = hi) range over one point
    for j in (0, 2):
        e = np.eye(5)[j]
        lows = linprog(e, A_eq=C, b_eq=d, bounds=bounds, method="highs")
        highs = linprog(-e, A_eq=C, b_eq=d, bounds=bounds, method="highs")
        assert lows.status == highs.status == 0                    # feasible
        assert highs.x[j] - lows.x[j] <= 1e-12 and abs(highs.x[j] - CORNER["hi"][j]) <= 1e-12
    res = check_matrix_pins_with_bounds(CORNER, C, d)
    assert np.abs(res.u - CORNER["hi"]).max() <= 1e-9


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_gait_matrix_pin_at_the_least_c_u_of_the_box_returns_that_corner(p, seed):
    """d = min of C u over the box: the only feasible point is the corner v that minimises
    each C_j u_j, with C's entries spread over six decades (the inputs that barely move the
    pin are the ones the penalised steps leave free: the steps are slow, and with rho capped
    at 1e6 times its start, pins that hang on an entry of 1e-6 went unmet in 60 steps)."""
    n = p["B"].shape[1]
    q = dict(p)
    q["lo"] = np.where(np.isfinite(p["lo"]), p["lo"], -1.5)
    q["hi"] = np.where(np.isfinite(p["hi"]), p["hi"], 1.5)
    rng = np.random.default_rng(seed)
    C = rng.choice([-1.0, 1.0], size=(1, n)) * 10.0 ** rng.uniform(-6, 0, n)
    v = np.where(C[0] > 0, q["lo"], q["hi"])
    d = C @ v
    res = check_matrix_pins_with_bounds(q, C, d)
    # every C_j (u_j - v_j) >= 0 inside the box, and they sum to C u - d
    gap = np.abs(C[0] * (res.u - v))
    assert gap.max() <= 1e-10 * (1 + np.abs(d).max() + np.abs(C).max() * np.abs(v).max())


def test_infeasible_matrix_pins_fall_back_with_a_message():
    res = tiltalloc.allocate(np.eye(2, 3), [1, 2], -np.ones(3), np.ones(3), method="gait",
                             pin=np.ones((1, 3)), pin_values=[5.0])  # sum u = 5 > 3
    assert res.status == Status.FALLBACK, res.message
    # the largest sum u inside the box is 3: the pin misses by 2
    assert "cannot be met inside the bounds" in res.message
    assert "misses pin_values by 2 (max norm)" in res.message
    assert np.all(np.abs(res.u) <= 1)


def test_feasible_matrix_pins_that_did_not_converge_say_so(monkeypatch):
    from tiltalloc.alloc.allocators import api

    monkeypatch.setattr(api, "_ALM_ITER", 1)  # one step cannot meet CORNER's pins (0.06 off)
    C, d = corner_pins()
    res = tiltalloc.allocate(**CORNER, method="gait", pin=C, pin_values=d)
    assert res.status == Status.FALLBACK
    assert "not met in 1 steps of the method of multipliers" in res.message
    assert "iterations each), though inside the bounds C u comes within" in res.message


# --- unbounded methods against numpy -------------------------------------------------------

@SETTINGS
@given(problems(bounded=False))
def test_pinv_family_matches_numpy(p):
    B, nu = p["B"], p["nu"]
    m, n = B.shape
    wu = p["weights"]
    up = np.zeros(n) if p["u_pref"] is None else p["u_pref"]
    tol = 1e-10
    rank = np.linalg.matrix_rank(B, tol=tol * np.linalg.norm(B, 2)) if np.any(B) else 0
    Wi = np.diag(1 / wu)
    refs = {"pinv": np.linalg.pinv(B, rcond=tol) @ nu,
            "wpinv": Wi @ np.linalg.pinv(B @ Wi, rcond=tol) @ nu,
            "nullspace": up + Wi @ np.linalg.pinv(B @ Wi, rcond=tol) @ (nu - B @ up)}
    for method, ref in refs.items():
        kw = dict(B=B, nu=nu, method=method)
        if method != "pinv":
            kw["weights"] = wu
        if method == "nullspace":
            kw["u_pref"] = up
        res = tiltalloc.allocate(**kw)
        assert res.status == (Status.OK if rank == m else Status.SINGULAR)
        scale = 1 + np.abs(ref).max()
        assert np.abs(res.u - ref).max() <= 1e-9 * scale, method


def tilt_rotor_jacobian() -> np.ndarray:
    """The raw tilt-rotor quadrotor's J at hover (6 x 8), from its definition."""
    mass, g, L, KF, KM = 0.429, 9.8, 0.1785, 8.048e-6, 2.423e-7
    Iinv = np.diag(1 / np.array([2.237568e-3, 2.985236e-3, 4.80374e-3]))
    arms = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], dtype=float)
    spin = np.array([-1, 1, -1, 1], dtype=float)
    ez = np.array([0.0, 0.0, 1.0])
    w = mass * g / (4 * KF)
    J = np.zeros((6, 8))
    for i, a in enumerate(arms):
        r = L * a
        nvec = ez                       # Rot(a, 0) e_z
        dn = np.cross(a, ez)            # d/dalpha Rot(a, alpha) e_z at 0 (Rodrigues)
        for col, d in ((i, nvec), (4 + i, w * dn)):
            J[:3, col] = KF * d / mass
            J[3:, col] = Iinv @ (np.cross(r, KF * d) - KM * spin[i] * d)
    return J


def test_tilt_rotor_jacobian_at_hover_is_not_singular():
    J = tilt_rotor_jacobian()
    cond = np.linalg.cond(J)
    assert 1e6 < cond < 1e7  # about 2e6, computed rather than assumed
    # the planar det test carried to 6 x 6 would call it singular
    G = J @ J.T
    assert np.linalg.det(G) < 1e-12 * np.trace(G) ** 6
    nu = np.array([0.3, -0.2, 1.0, 0.5, -0.4, 0.2])
    res = tiltalloc.allocate(J, nu, method="pinv")
    assert res.status == Status.OK
    ref = np.linalg.pinv(J) @ nu
    np.testing.assert_allclose(res.u, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


# --- the API's contract ----------------------------------------------------------------------

def test_bad_input_is_a_one_line_config_error():
    B = np.ones((2, 3))
    cases = [(dict(lo=[0, 0, 1], hi=[1, 1, 0]), r"lo > hi at input 2"),
             (dict(method="nope"), r"unknown method 'nope'; accepted: pinv, wpinv"),
             (dict(weights=[1, 0, 1]), r"weights\[0, 1\] = .* must be finite and > 0"),
             (dict(lo=[0, np.nan, 0]), r"lo\[1\] is NaN"),
             (dict(epsilon=0.0), r"epsilon.* must be finite and > 0"),
             (dict(method="gait"), r"method 'gait' needs pin"),
             (dict(method="pinv", pin=[0], pin_values=[1]), r"pin applies to the methods"),
             (dict(working_set=[0, 2, 0]), r"working_set entries must be -1"),
             (dict(lo=[0, 0]), r"lo must have shape \(3,\)")]
    for kw, match in cases:
        with pytest.raises(ConfigError, match=match) as info:
            tiltalloc.allocate(B, [1.0, 2.0], **kw)
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="accepted: 1 to 8 objectives"):
        tiltalloc.allocate(np.ones((9, 9)), np.ones(9))
    with pytest.raises(ConfigError, match="1 to 16 inputs"):
        tiltalloc.allocate(np.ones((2, 17)), np.ones(2))
    with pytest.raises(ConfigError, match=r"nu must have shape \(2,\)"):
        tiltalloc.allocate(B, [1.0])
    with pytest.raises(ConfigError, match=r"lo > hi at problem 1, input 0"):
        tiltalloc.allocate_many(B, np.ones((2, 2)), lo=[[0, 0, 0], [2, 0, 0]], hi=[1, 1, 1])


@pytest.mark.parametrize("method", ["qp", "pinv", "rpi", "nullspace"])
def test_nonfinite_data_is_a_status_with_a_message(method):
    B = np.ones((3, 4))
    B[1, 2] = np.nan
    res = tiltalloc.allocate(B, [1, 2, 3], lo=[0.5, -1, -1, -2], hi=[1, 1, 1, -1],
                             method=method)
    assert res.status == Status.NONFINITE and "non-finite entries in B" in res.message
    np.testing.assert_array_equal(res.u, [0.5, 0, 0, -1])
    res = tiltalloc.allocate(np.ones((3, 4)), [1, np.inf, 3], method=method)
    assert res.status == "nonfinite" and "nu" in res.message
    out = tiltalloc.allocate_many(np.ones((3, 4)), [[1, 2, 3], [1, np.nan, 3]], method=method)
    assert out.status_names[1] == "nonfinite" and out.status[0] != Status.NONFINITE


def test_allocate_many_equals_a_loop_of_allocate():
    rng = np.random.default_rng(7)
    N, m, n = 30, 4, 6
    B = rng.normal(size=(N, m, n))
    nu = rng.normal(size=(N, m)) * 2
    lo = -rng.uniform(0.1, 1, (N, n))
    hi = rng.uniform(0.1, 1, n)                     # shared
    eps = 10.0 ** rng.uniform(-6, -2, N)            # stacked
    wu = rng.uniform(0.5, 2, n)                     # shared
    wv = rng.uniform(0.5, 2, (N, m))                # stacked
    up = rng.normal(size=(N, n))
    for method in ("qp", "rpi", "wpinv", "nullspace"):
        out = tiltalloc.allocate_many(B, nu, lo, hi, method=method, epsilon=eps, weights=wu,
                                      output_weights=wv, u_pref=up)
        for i in range(N):
            r = tiltalloc.allocate(B[i], nu[i], lo[i], hi, method=method, epsilon=eps[i],
                                   weights=wu, output_weights=wv[i], u_pref=up[i])
            np.testing.assert_array_equal(out.u[i], r.u)
            assert out.status[i] == r.status and out.iterations[i] == r.iterations
            np.testing.assert_array_equal(out.working_set[i], r.working_set)
    # B shared
    out = tiltalloc.allocate_many(B[0], nu, lo, hi)
    r = tiltalloc.allocate(B[0], nu[3], lo[3], hi)
    np.testing.assert_array_equal(out.u[3], r.u)


@pytest.mark.parametrize("shape", [(4, 6), (6, 8), (6, 12), (1, 1), (8, 16)])
@pytest.mark.parametrize("backend", ["qp-osqp", "qp-daqp"])
def test_library_backends_solve_m_by_n(shape, backend):
    rng = np.random.default_rng(sum(shape))
    m, n = shape
    B = rng.normal(size=shape)
    nu = 3 * rng.normal(size=m)
    lo, hi = -np.ones(n), np.ones(n)
    ref = tiltalloc.allocate(B, nu, lo, hi, epsilon=1e-4)
    got = tiltalloc.allocate(B, nu, lo, hi, method=backend, epsilon=1e-4)
    assert got.status == ref.status
    np.testing.assert_allclose(got.u, ref.u, atol=1e-6)
    # and through the Allocator interface
    a = make_allocator(backend, epsilon=1e-4)
    np.testing.assert_allclose(a.allocate(AllocationProblem(B, nu, lo, hi, np.zeros(n))).u,
                               ref.u, atol=1e-6)


def test_every_installed_library_backend_solves_6_by_8():
    from tiltalloc.alloc.allocators.api import accepted_methods

    rng = np.random.default_rng(68)
    B, nu = rng.normal(size=(6, 8)), 3 * rng.normal(size=6)
    lo, hi = -np.ones(8), np.ones(8)
    ref = tiltalloc.allocate(B, nu, lo, hi, epsilon=1e-4)
    tol = {"qp-highs": 1e-6, "qp-scs": 1e-6}  # registered, not references (library.py)
    for name in [m for m in accepted_methods() if m.startswith("qp-")]:
        got = tiltalloc.allocate(B, nu, lo, hi, method=name, epsilon=1e-4)
        np.testing.assert_allclose(got.u, ref.u, atol=tol.get(name, 1e-8), err_msg=name)


@pytest.mark.parametrize("method", ["pinv", "wpinv", "nullspace", "rpi", "qp", "gait"])
def test_builtin_allocators_take_m_by_n(method):
    rng = np.random.default_rng(3)
    B = rng.normal(size=(4, 6))
    nu = rng.normal(size=4)
    lo, hi, up = -np.ones(6), np.ones(6), 0.1 * rng.normal(size=6)
    opts = dict(weights=[1, 2, 1, 2, 1, 2], epsilon=1e-4, use_preference=True)
    res = make_allocator(method, **opts).allocate(AllocationProblem(B, nu, lo, hi, up))
    kw = {} if method == "pinv" else dict(weights=opts["weights"])
    if method == "gait":
        kw.update(pin=[5], pin_values=[up[5]])
    ref = tiltalloc.allocate(B, nu, lo, hi, method=method, epsilon=1e-4, u_pref=up, **kw)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-12)
    assert res.status == ref.status


def test_registry_listing_imports_no_method_module():
    """The import cycle base -> builtin -> base is gone: listing imports builtin not at all."""
    code = """
import json, sys
from tiltalloc.alloc.allocators import available_allocators, registrations
names = available_allocators()
print(json.dumps({"builtin": "tiltalloc.alloc.allocators.builtin" in sys.modules,
                  "pinv": registrations()["pinv"].target, "n": len(names)}))
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["builtin"] is False
    assert out["pinv"] == "tiltalloc.alloc.allocators.builtin:Pinv"
    # a class imported directly still carries its registered name
    from tiltalloc.alloc.allocators.builtin import ActiveSetQP, GaitSchedule

    assert (ActiveSetQP.name, GaitSchedule.name) == ("qp", "gait")


def test_iteration_cap_is_a_fallback_status_with_a_feasible_u():
    rng = np.random.default_rng(9)
    B, nu = rng.normal(size=(4, 6)), 5 * rng.normal(size=4)
    lo, hi = -0.1 * np.ones(6), 0.1 * np.ones(6)
    full = tiltalloc.allocate(B, nu, lo, hi)
    assert full.iterations > 1
    res = tiltalloc.allocate(B, nu, lo, hi, max_iter=1)
    assert res.status == Status.FALLBACK and "iteration cap (1)" in res.message
    assert np.all((lo <= res.u) & (res.u <= hi))
    for bad, match in ((dict(max_iter=0), "max_iter"), (dict(rank_tol=2.0), "rank_tol")):
        with pytest.raises(ConfigError, match=match):
            tiltalloc.allocate(B, nu, **bad)


def test_index_pins_through_a_library_backend_agree_with_gait():
    rng = np.random.default_rng(10)
    B, nu = rng.normal(size=(6, 8)), 3 * rng.normal(size=6)
    lo, hi = -np.ones(8), np.ones(8)
    kw = dict(pin=[1, 4], pin_values=[0.5, -2.0], epsilon=1e-4)
    ref = tiltalloc.allocate(B, nu, lo, hi, method="gait", **kw)
    got = tiltalloc.allocate(B, nu, lo, hi, method="qp-daqp", **kw)
    np.testing.assert_allclose(got.u, ref.u, atol=1e-8)
    assert got.u[4] == -2.0 and ref.status == got.status


def test_planar_and_general_paths_find_the_same_optimum():
    """A 2 x 3 problem: the loops' fixed-size qp (Allocator interface) and the general one."""
    rng = np.random.default_rng(11)
    qp = make_allocator("qp", epsilon=1e-6)
    for _ in range(20):
        B, nu = rng.normal(size=(2, 3)), 3 * rng.normal(size=2)
        lo, hi = -rng.uniform(0.1, 1, 3), rng.uniform(0.1, 1, 3)
        qp.reset()
        planar = qp.allocate(AllocationProblem(B, nu, lo, hi, np.zeros(3)))
        general = tiltalloc.allocate(B, nu, lo, hi, epsilon=1e-6)
        np.testing.assert_allclose(planar.u, general.u, atol=1e-9)
        assert int(planar.status) == int(general.status)


def test_the_battery_draws_general_shapes_for_a_method_that_claims_them():
    from tiltalloc import AllocationResult, Allocator
    from tiltalloc.testing import (
        GENERAL_SHAPES,
        assert_allocates_finite,
        degenerate_problems,
        random_problems,
        resolve_allocator,
    )

    class TwoRowsOnly(Allocator):
        any_shape = True  # claimed, wrongly

        def allocate(self, p):
            return AllocationResult(np.linalg.lstsq(p.B[:2], p.nu[:2], rcond=None)[0][:3])

    assert resolve_allocator(TwoRowsOnly).any_shape and not resolve_allocator(
        type("Plain", (Allocator,), {"allocate": TwoRowsOnly.allocate})).any_shape
    assert resolve_allocator("qp").any_shape and resolve_allocator("qp-daqp").any_shape
    assert {p.B.shape for sh in GENERAL_SHAPES for p in random_problems(shape=sh)} == set(
        GENERAL_SHAPES)
    assert {p.B.shape for p in degenerate_problems("fl3", "nonfinite-nu", (6, 8))} == {(6, 8)}
    with pytest.raises(AssertionError, match=r"u has shape \(3,\), expected \(6,\)"):
        assert_allocates_finite(TwoRowsOnly(), random_problems(shape=(4, 6)))
