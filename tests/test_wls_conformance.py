"""External conformance: the wls-alloc / ActiveSetCtlAlloc regression set (issue 20, part 3).

The set (``tests/data/wls_alloc/``, see its ``NOTICE.md``): 1000 cases of 4 objectives and
6 actuators, each with effectiveness ``G``, weights ``W_v`` and ``W_u``, bounds, an initial
guess ``u0``, a preferred input ``u_p`` and the solution of the C solver (QR_NAIVE, float32,
cold start from ``u0``). Upstream solves ``min ||A u - b||`` with

    A = [W_v G; gamma W_u'],  b = [W_v v; gamma W_u' u_p],  W_u' = W_u / min(W_u),

which is tiltalloc's form with ``epsilon = gamma**2``, input weights ``W_u'`` and output
weights ``W_v``. ``gamma`` is upstream's Gershgorin estimate (``src/setup.rs``, theta = 2e-9,
condition bound 4e5), recomputed here in float32 in upstream's order of operations.

Two references, both computed here at run time and neither from the code under test:

- the C reference solution, to 1e-4 (upstream's own tolerance; the C solver runs in float32);
- the exact optimum of the float64 problem, found by enumerating all 3^6 = 729 working sets
  (each input free, at its lower or at its upper bound): each is an equality-constrained least
  squares solved by QR in float64; the optimum is the one candidate that is feasible and has
  multipliers of the right sign. Because A has full column rank (checked), the problem is
  strictly convex and that point is unique (checked: exactly one candidate passes, and it is
  also the cheapest feasible candidate).

Errors are the max abs difference over the six inputs, the worst over the cases.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "wls_alloc" / "cases.npz"
C_REF_TOL = 1e-4   # upstream's tolerance against the float32 C solver
EXACT_TOL = 1e-8   # against the float64 optimum
N_IN, N_OUT = 6, 4


# --- the mapping ------------------------------------------------------------------------------

def upstream_gamma(G, wv, wu, *, theta=2e-9, cond_bound=4e5, c_convention=True):
    """gamma and the normalised W_u', per case, as upstream's ``setup_a`` computes them.

    float32 throughout, in upstream's order of operations (vectorised over cases only).
    With ``c_convention`` the Gershgorin matrix is ``a2[i][j] = (G G^T)_ij wv_i^2`` for
    ``i <= j``, mirrored, as upstream does; without it, ``(W_v G)(W_v G)^T`` (the wrong guess).
    """
    f = np.float32
    G, wv, wu = (np.asarray(x, dtype=f) for x in (G, wv, wu))
    N, nv, nu = G.shape
    a2 = np.zeros((N, nv, nv), f)
    for i in range(nv):
        for j in range(i, nv):
            s = np.zeros(N, f)
            for k in range(nu):
                s = s + G[:, i, k] * G[:, j, k]
            a2[:, i, j] = (s * wv[:, i]) * (wv[:, i] if c_convention else wv[:, j])
            a2[:, j, i] = a2[:, i, j]
    min_diag = np.maximum(wu.min(axis=1), f(1e-6))
    inv = f(1.0) / min_diag
    wu_n = wu * inv[:, None]
    max_diag = wu.max(axis=1) * inv
    max_sig = np.zeros(N, f)
    for i in range(nv):
        r = np.zeros(N, f)
        for j in range(nv):
            if j != i:
                r = r + np.abs(a2[:, i, j])
        max_sig = np.maximum(max_sig, a2[:, i, i] + r)
    g_est = np.sqrt(max_sig / f(cond_bound))
    g_theta = np.sqrt(max_sig) * f(theta) / max_diag
    return np.where(g_est > g_theta, g_est, g_theta), wu_n


def least_squares_form(case, gamma, wu_n):
    """Upstream's (A, b) in float64, from the float32 data and gamma."""
    G, wv, v, up = (case[k].astype(float) for k in ("G", "wv", "v", "up"))
    g, W = gamma.astype(float), wu_n.astype(float)
    A = np.concatenate([wv[:, :, None] * G, g[:, None, None] * (np.eye(N_IN) * W[:, None, :])],
                       axis=1)
    b = np.concatenate([wv * v, g[:, None] * W * up], axis=1)
    return A, b


# --- the exact oracle -------------------------------------------------------------------------

def kkt_violation(A, b, lb, ub, u):
    """Largest relative KKT violation of min ||A u - b||^2, lb <= u <= ub, per case.

    Gradient g = A^T (A u - b): zero where lb < u < ub, >= 0 at lb, <= 0 at ub (at a bound
    within 1e-12 (1 + |bound|)); relative to ``max|A| (|b| + max|A| max|u|)``, the size of
    the terms g is summed from. Infeasibility relative to 1 + |bound|.
    """
    grad = np.einsum("kij,ki->kj", A, np.einsum("kij,kj->ki", A, u) - b)
    a = np.abs(A).max(axis=(1, 2))
    scale = (a * (np.abs(b).max(axis=1) + a * np.abs(u).max(axis=1)))[:, None]
    at_lo = u <= lb + 1e-12 * (1 + np.abs(lb))
    at_hi = u >= ub - 1e-12 * (1 + np.abs(ub))
    g = np.where(at_lo & at_hi, 0.0, np.where(at_lo, np.minimum(grad, 0.0),
                                              np.where(at_hi, np.maximum(grad, 0.0), grad)))
    infeas = np.maximum(lb - u, u - ub).clip(min=0.0) / (1 + np.maximum(np.abs(lb), np.abs(ub)))
    return np.maximum(np.abs(g / scale).max(axis=1), infeas.max(axis=1))


def enumerate_working_sets(A, b, lb, ub, kkt_tol=1e-9):
    """The KKT point of every case by enumerating its 3^n working sets.

    Cases are vectorised; the 2^n free sets each take one stacked QR of A's free columns,
    shared by the 2^(n - |free|) patterns of lower/upper bounds on the rest.

    Returns
    -------
    u_kkt : (N, n) the candidate that passes the KKT test (NaN where none does)
    ws_kkt : (N, n) its working set: -1 at lo, 0 free, +1 at hi (the first, if several pass)
    n_kkt : (N,) how many candidates pass
    spread : (N,) max abs difference between passing candidates (0 if one)
    u_best, cost_best : the cheapest feasible candidate and its cost ||A u - b||^2
    """
    N, _, n = A.shape
    u_kkt = np.full((N, n), np.nan)
    ws_kkt = np.zeros((N, n), dtype=int)
    n_kkt = np.zeros(N, dtype=int)
    spread = np.zeros(N)
    u_best = np.full((N, n), np.nan)
    cost_best = np.full(N, np.inf)
    for mask in range(1 << n):
        free = [i for i in range(n) if mask >> i & 1]
        fixed = [i for i in range(n) if not mask >> i & 1]
        if free:
            Q, R = np.linalg.qr(A[:, :, free])
        for pattern in itertools.product((False, True), repeat=len(fixed)):
            u = np.zeros((N, n))
            ws = np.zeros(n, dtype=int)
            for i, upper in zip(fixed, pattern, strict=True):
                u[:, i] = ub[:, i] if upper else lb[:, i]
                ws[i] = 1 if upper else -1
            if free:
                r = b - np.einsum("kij,kj->ki", A, u)
                qtr = np.einsum("kij,ki->kj", Q, r)
                u[:, free] = np.linalg.solve(R, qtr[..., None])[..., 0]
            feasible = np.all((u >= lb - 1e-12 * (1 + np.abs(lb)))
                              & (u <= ub + 1e-12 * (1 + np.abs(ub))), axis=1)
            cost = ((np.einsum("kij,kj->ki", A, u) - b) ** 2).sum(axis=1)
            better = feasible & (cost < cost_best)
            u_best[better], cost_best[better] = u[better], cost[better]
            ok = feasible & (kkt_violation(A, b, lb, ub, u) <= kkt_tol)
            first = ok & (n_kkt == 0)
            again = ok & ~first
            u_kkt[first] = u[first]
            ws_kkt[first] = ws
            spread[again] = np.maximum(spread[again], np.abs(u - u_kkt).max(axis=1)[again])
            n_kkt += ok
    return u_kkt, ws_kkt, n_kkt, spread, u_best, cost_best


# --- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def case():
    with np.load(DATA) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def problem(case):
    """The float64 problem per case: A, b, bounds, and tiltalloc's parameters."""
    gamma, wu_n = upstream_gamma(case["G"], case["wv"], case["wu"])
    A, b = least_squares_form(case, gamma, wu_n)
    return {
        "A": A, "b": b, "lb": case["lb"].astype(float), "ub": case["ub"].astype(float),
        "B": case["G"].astype(float), "nu": case["v"].astype(float),
        "epsilon": gamma.astype(float) ** 2, "weights": wu_n.astype(float),
        "output_weights": case["wv"].astype(float), "u_pref": case["up"].astype(float),
        "u0": case["u0"].astype(float), "c_ref": case["c_ref_us"].astype(float),
        "c_iter": case["c_ref_iter"].astype(int),
    }


@pytest.fixture(scope="module")
def oracle(problem):
    p = problem
    u, ws, n_kkt, spread, u_best, cost = enumerate_working_sets(p["A"], p["b"], p["lb"], p["ub"])
    return {"u": u, "ws": ws, "n_kkt": n_kkt, "spread": spread, "u_best": u_best, "cost": cost}


def max_err(u, ref):
    """Per case, the max abs difference over the inputs."""
    return np.abs(np.asarray(u, dtype=float) - ref).max(axis=1)


# --- the data, the mapping and the oracle -----------------------------------------------------

def test_data_is_the_upstream_set(case):
    assert case["G"].shape == (1000, N_OUT, N_IN)
    assert str(case["source_commit"]) == "77310d0f5cff8d92a48dc915edb413d3a3b19fc9"
    assert np.all(case["c_ref_exit"] == 0)  # every C reference is a converged solve
    assert np.all(case["lb"] < case["ub"])
    assert np.all(np.isfinite(case["c_ref_us"]))


def test_oracle_point_is_unique_and_optimal(problem, oracle):
    # strictly convex: A has full column rank in every case
    sigma = np.linalg.svd(problem["A"], compute_uv=False)
    assert sigma[:, -1].min() > 0.1 and (sigma[:, 0] / sigma[:, -1]).max() < 1e3
    # one working set passes in every case: strict complementarity (no bound with a zero
    # multiplier), so the optimal working set is unique too
    assert np.all(oracle["n_kkt"] == 1), np.flatnonzero(oracle["n_kkt"] != 1)
    # the KKT point is also the cheapest feasible candidate (the optimum lies on some face)
    assert max_err(oracle["u"], oracle["u_best"]).max() <= 1e-12
    p = problem
    assert kkt_violation(p["A"], p["b"], p["lb"], p["ub"], oracle["u"]).max() <= 1e-9


def test_mapping_reproduces_the_c_reference(problem, oracle):
    """The mapping (gamma, W_u') is right: the exact optimum is the C solution to 1e-4."""
    err = max_err(oracle["u"], problem["c_ref"])
    assert err.max() <= C_REF_TOL, (err.max(), int(err.argmax()))


def test_wrong_gershgorin_convention_misses(case, problem):
    """(W_v G)(W_v G)^T instead of upstream's a2 moves gamma by ~2 %: most cases then miss."""
    g_ok, _ = upstream_gamma(case["G"], case["wv"], case["wu"])
    g_bad, wu_n = upstream_gamma(case["G"], case["wv"], case["wu"], c_convention=False)
    assert np.median(np.abs(g_bad / g_ok - 1)) > 0.01
    rows = slice(0, None, 5)  # every 5th case is enough to show it (and twice as quick)
    A, b = least_squares_form({k: v[rows] for k, v in case.items() if v.ndim}, g_bad[rows],
                              wu_n[rows])
    u_bad = enumerate_working_sets(A, b, problem["lb"][rows], problem["ub"][rows])[0]
    assert np.mean(max_err(u_bad, problem["c_ref"][rows]) > C_REF_TOL) > 0.5


def test_bvls_is_not_a_safe_oracle(problem, oracle):
    """scipy's BVLS stops short on case 979 (cost 18.647 where the optimum is 18.559)."""
    from scipy.optimize import lsq_linear

    k = 979
    p = problem
    res = lsq_linear(p["A"][k], p["b"][k], bounds=(p["lb"][k], p["ub"][k]), method="bvls")
    cost = 2 * res.cost  # scipy's cost is half the squared residual
    assert oracle["cost"][k] == pytest.approx(18.559, abs=1e-3)
    assert cost > oracle["cost"][k] + 0.05
    assert kkt_violation(p["A"][k:k + 1], p["b"][k:k + 1], p["lb"][k:k + 1], p["ub"][k:k + 1],
                         res.x[None]).max() > 1e-6  # the oracle accepts 1e-9


# --- tiltalloc against both references --------------------------------------------------------

def _keywords(problem, rows=slice(None)):
    p = problem
    return {"weights": p["weights"][rows], "output_weights": p["output_weights"][rows],
            "epsilon": p["epsilon"][rows], "u_pref": p["u_pref"][rows], "u0": p["u0"][rows]}


def _check(u, problem, oracle, rows=slice(None), c_tol=C_REF_TOL, exact_tol=EXACT_TOL):
    e_c = max_err(u, problem["c_ref"][rows])
    e_x = max_err(u, oracle["u"][rows])
    assert e_c.max() <= c_tol, ("vs C reference", e_c.max(), int(e_c.argmax()))
    assert e_x.max() <= exact_tol, ("vs exact optimum", e_x.max(), int(e_x.argmax()))


def test_qp_allocate_many_solves_all_1000(problem, oracle):
    """Cold start from each case's u0 with an empty working set, as the C harness does."""
    import tiltalloc

    p = problem
    out = tiltalloc.allocate_many(p["B"], p["nu"], p["lb"], p["ub"], method="qp",
                                  **_keywords(p))
    at_bound = (oracle["ws"] != 0).any(axis=1)
    expected = np.where(at_bound, int(tiltalloc.Status.AT_BOUND), int(tiltalloc.Status.OK))
    assert np.array_equal(out.status, expected), np.unique(out.status)
    _check(out.u, p, oracle)
    # the reported working set is the optimum's (unique, see above)
    wrong = np.flatnonzero((out.working_set != oracle["ws"]).any(axis=1))
    assert wrong.size == 0, wrong[:10]
    # the same iteration from the same start: the C solver's iteration counts (a few cases
    # differ: float32 rounding in C decides near-ties between blocking bounds differently)
    assert np.mean(out.iterations == p["c_iter"]) >= 0.95


def test_qp_allocate_one_by_one(problem, oracle):
    """The single-problem API solves all 1000 too, each call a cold start."""
    import tiltalloc

    p = problem
    rows = np.arange(len(p["nu"]))
    U = np.empty((len(rows), N_IN))
    for r, k in enumerate(rows):
        kw = {key: v[k] for key, v in _keywords(p).items()}
        res = tiltalloc.allocate(p["B"][k], p["nu"][k], p["lb"][k], p["ub"][k], method="qp",
                                 working_set=np.zeros(N_IN, dtype=int), **kw)
        assert res.status in (tiltalloc.Status.OK, tiltalloc.Status.AT_BOUND), (k, res.message)
        U[r] = res.u
    _check(U, p, oracle, rows)


@pytest.mark.parametrize("method, tol", [("qp-daqp", 1e-8), ("qp-osqp", 1e-6)])
def test_library_backends_cross_check(problem, oracle, method, tol):
    """The reference backends, on every 20th case, at their own (looser) accuracy."""
    import tiltalloc

    p = problem
    rows = slice(0, None, 20)
    out = tiltalloc.allocate_many(p["B"][rows], p["nu"][rows], p["lb"][rows], p["ub"][rows],
                                  method=method, **_keywords(p, rows))
    solved = (int(tiltalloc.Status.OK), int(tiltalloc.Status.AT_BOUND))
    assert np.isin(out.status, solved).all(), np.unique(out.status)
    e = max_err(out.u, oracle["u"][rows])
    assert e.max() <= tol, (method, e.max())
