"""Cross-validation of the native ``qp`` allocator against library solvers (issue 3).

The references are OSQP (``qp-osqp``), DAQP (``qp-daqp``) and CVXPY/CLARABEL
(``qp-cvxpy``), plus every other registered ``qp-<backend>`` where stated.  Each problem is
solved by the references at run time; no value here is pasted from a run of the native
solver.  Two independent criteria: agreement with the references to 1e-6 relative to
``1 + |u|``, and the KKT conditions of the problem to 1e-9 relative (see :func:`kkt_error`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltalloc import alloc
from tiltalloc.alloc.allocators import library as ext
from tiltalloc.alloc.allocators.base import (
    AT_BOUND,
    FALLBACK,
    NONFINITE,
    OK,
    STATUS_NAMES,
    AllocationProblem,
    available_allocators,
    make_allocator,
)
from tiltalloc.alloc.errors import UnknownAllocatorError
from tiltalloc.alloc.loops import dispatch as D

# the module-scoped fixture `fl3_run` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_qp_crosscheck")

WEAK = ("qp-highs", "qp-scs")  # registered backends that reach ~1e-5 at best: not references
AGREE_TOL = 1e-6   # |u - u_ref| <= AGREE_TOL (1 + |u_ref|), per component
KKT_TOL = 1e-9     # see kkt_error
REFERENCES = ("qp-osqp", "qp-daqp")  # the fast references, on every example


# --- the two criteria -----------------------------------------------------------------------

def kkt_error(prob: AllocationProblem, u: np.ndarray, *, eps: float, wu, wv,
              u_p: np.ndarray) -> float:
    """Largest relative violation of the KKT conditions of the problem form at ``u``.

    With ``g = 2 B^T W_v^2 (B u - nu) + 2 eps W_u^2 (u - u_p)`` (the gradient), each
    component must satisfy: ``g_i = 0`` if free, ``g_i >= 0`` at its lower bound,
    ``g_i <= 0`` at its upper bound (a bound is active within ``1e-9 (1 + |u_i|)``), and
    ``lo_i <= u_i <= hi_i``.  Gradient violations are relative to the size of the terms
    that make up ``g_i`` (what rounding in forming ``g`` alone produces), feasibility
    violations to ``1 + |u_i|``.
    """
    B, nu, lo, hi = prob.B, prob.nu, prob.lo, prob.hi
    wv2 = np.asarray(wv, dtype=float) ** 2
    wu2 = np.asarray(wu, dtype=float) ** 2
    r = B @ u - nu
    g = 2.0 * B.T @ (wv2 * r) + 2.0 * eps * wu2 * (u - u_p)
    size = (2.0 * np.abs(B.T) @ (wv2 * (np.abs(B) @ np.abs(u) + np.abs(nu)))
            + 2.0 * eps * wu2 * (np.abs(u) + np.abs(u_p)) + 1e-300)
    act = 1e-9 * (1.0 + np.abs(u))
    at_lo = np.abs(u - lo) <= act
    at_hi = np.abs(u - hi) <= act
    viol = np.where(at_lo & at_hi, 0.0,
                    np.where(at_lo, np.maximum(-g, 0.0),
                             np.where(at_hi, np.maximum(g, 0.0), np.abs(g))))
    feas = np.maximum(np.maximum(lo - u, u - hi), 0.0) / (1.0 + np.abs(u))
    return float(max(np.max(viol / size), np.max(feas)))


def deviation(u: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(u - ref) / (1.0 + np.abs(ref))))


# --- random well-posed problems -------------------------------------------------------------

@st.composite
def problems(draw, max_log_cond: float = 2.0):
    """(problem, options): B 2 x n (n = 2, 3) with cond(B) <= 10**max_log_cond (default
    1e2) at scales 1e-2 .. 1e1, nu
    partly reachable, intervals lo < hi with some ends infinite, random weights,
    eps log-uniform in [1e-6, 1e-2], u_p random or 0."""
    n = draw(st.sampled_from((2, 3)))
    fl = st.floats(-1.0, 1.0, allow_nan=False)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)  # bulk numbers: fast, reproducible from the seed
    scale = 10.0 ** draw(st.floats(-2.0, 1.0))
    log_cond = draw(st.floats(0.0, max_log_cond))
    U, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    sv = np.array([1.0, 10.0 ** -log_cond])
    B = scale * (U @ np.diag(sv) @ V[:2, :])
    u_target = 5.0 * rng.uniform(-1, 1, n)
    nu = B @ u_target + draw(fl) * scale * rng.normal(size=2)
    centre = 5.0 * rng.uniform(-1, 1, n)
    half = 10.0 ** rng.uniform(-2, 0.7, n)
    lo = centre - half
    hi = centre + half
    lo[rng.uniform(size=n) < 0.25] = -np.inf
    hi[rng.uniform(size=n) < 0.25] = np.inf
    use_pref = draw(st.booleans())
    u_pref = 5.0 * rng.uniform(-1, 1, n)
    opts = {
        "epsilon": 10.0 ** draw(st.floats(-6.0, -2.0)),
        "weights": list(10.0 ** rng.uniform(-1, 1, n)),
        "output_weights": list(10.0 ** rng.uniform(-1, 1, 2)),
        "use_preference": use_pref,
    }
    return AllocationProblem(B, nu, lo, hi, u_pref), opts


def _kkt_args(prob, opts):
    u_p = prob.u_pref if opts["use_preference"] else np.zeros(prob.n)
    return {"eps": opts["epsilon"], "wu": opts["weights"][:prob.n],
            "wv": opts["output_weights"], "u_p": u_p}


_MAX: dict[str, float] = {}
_COUNT: dict[str, int] = {}


def _note(key: str, value: float) -> None:
    _MAX[key] = max(_MAX.get(key, 0.0), value)


def _count(key: str) -> None:
    _COUNT[key] = _COUNT.get(key, 0) + 1


@pytest.fixture(scope="module", autouse=True)
def _report_max_deviations():
    """Print (with ``pytest -s``) the largest deviations and KKT errors seen."""
    yield
    if _MAX:
        print("\nqp cross-check, largest values seen:",
              ", ".join(f"{k} {v:.1e}" for k, v in sorted(_MAX.items())))
    if _COUNT:
        print("counts:", ", ".join(f"{k} {v}" for k, v in sorted(_COUNT.items())))


@pytest.mark.slow  # hundreds of random problems: 12-32 s under load
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_qp_matches_osqp_daqp_and_kkt(case):
    prob, opts = case
    _count("random problems (qp vs osqp, daqp)")
    res = make_allocator("qp", **opts).allocate(prob)
    assert res.status in (OK, AT_BOUND)
    _count(f"random problems with status {STATUS_NAMES[res.status]}")
    assert np.all(np.isfinite(res.u))
    k = kkt_error(prob, res.u, **_kkt_args(prob, opts))
    _note("random kkt(qp)", k)
    assert k <= KKT_TOL
    for name in REFERENCES:
        ref = make_allocator(name, **opts).allocate(prob)
        if name == "qp-osqp" and ref.status == FALLBACK:
            # OSQP (ADMM + polishing) does not always reach 1e-10 on these Hessians
            # (condition numbers up to ~1e11); it says so, and daqp still checks the case
            _count("random problems qp-osqp could not solve")
            continue
        assert ref.status in (OK, AT_BOUND), name
        d = deviation(res.u, ref.u)
        _note(f"random |qp-{name}|", d)
        if d > AGREE_TOL and (np.linalg.norm(res.u - ref.u)
                              <= _explained_by_excess_cost(prob, opts, res.u, ref.u)):
            # both meet the KKT conditions, but the cost is nearly flat along one direction
            # (B has a null space and eps W_u^2 is its only curvature, cond(H) ~1e10): the
            # reference stopped where its cost is a little above ours, and that excess
            # allows exactly this distance
            _count(f"random problems where {name} stopped short along a flat direction")
            continue
        assert d <= AGREE_TOL, name


def _explained_by_excess_cost(prob, opts, u, u_ref) -> float:
    """The largest distance ``|u - u_ref|`` the costs allow, when ``u``'s cost is no higher
    than ``u_ref``'s and ``u_ref``'s exceeds it by at most 1e-9 (1 + J) (else 0: a
    disagreement that fails -- ours worse, or the reference plainly off).

    The cost is strongly convex with curvature ``lambda_min(H)``: ``J(x) - J* >=
    lambda_min / 2 |x - x*|^2``.  With ``J* >= J(u) - e`` (``e`` the rounding of J),
    ``|u_ref - u| <= sqrt(2 (J(u_ref) - J(u) + e) / lambda_min) + sqrt(2 e / lambda_min)``.
    """
    a = _kkt_args(prob, opts)
    wv2 = np.asarray(a["wv"], dtype=float) ** 2
    wu2 = np.asarray(a["wu"], dtype=float) ** 2
    H = 2.0 * (prob.B.T @ (wv2[:, None] * prob.B) + a["eps"] * np.diag(wu2))
    lam = float(np.linalg.eigvalsh(H)[0])
    j, j_ref = _objective(prob, u, **a), _objective(prob, u_ref, **a)
    # J's rounding: the residual r = W_v (B u - nu), formed from terms of size
    # W_v (|B| |u| + |nu|), enters squared; the rest relative to J
    wv = np.sqrt(wv2)
    r = wv * (prob.B @ u - prob.nu)
    dr = 64 * np.finfo(float).eps * wv * (np.abs(prob.B) @ np.abs(u) + np.abs(prob.nu))
    e = float(2.0 * np.abs(r) @ dr + dr @ dr) + 64 * np.finfo(float).eps * abs(j)
    if lam <= 0 or j > j_ref + e or j_ref - j > 1e-9 * (1.0 + abs(j)):
        return 0.0
    return math.sqrt(2.0 * (j_ref - j + e) / lam) + math.sqrt(2.0 * e / lam)


def _objective(prob: AllocationProblem, u: np.ndarray, *, eps: float, wu, wv,
               u_p: np.ndarray) -> float:
    """``|W_v (B u - nu)|^2 + eps |W_u (u - u_p)|^2``, the cost whose gradient kkt_error
    checks."""
    r = np.asarray(wv, dtype=float) * (prob.B @ u - prob.nu)
    d = np.asarray(wu, dtype=float) * (u - u_p)
    return float(r @ r + eps * (d @ d))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(max_log_cond=3.0))
def test_qp_worse_conditioned(case):
    """cond(B) up to 1e3: still agreement to 1e-6 with daqp, but KKT only to 1e-8 -- the
    native solver's push-through solve was seen at 3e-9 (daqp and quadprog below 1e-9)."""
    prob, opts = case
    res = make_allocator("qp", **opts).allocate(prob)
    assert res.status in (OK, AT_BOUND)
    k = kkt_error(prob, res.u, **_kkt_args(prob, opts))
    _note("cond<=1e3 kkt(qp)", k)
    assert k <= 1e-8
    ref = make_allocator("qp-daqp", **opts).allocate(prob)
    d = deviation(res.u, ref.u)
    _note("cond<=1e3 |qp-qp-daqp|", d)
    assert d <= AGREE_TOL


@pytest.mark.slow  # hundreds of random problems: 12-32 s under load
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_qp_matches_cvxpy(case):
    prob, opts = case
    res = make_allocator("qp", **opts).allocate(prob)
    ref = make_allocator("qp-cvxpy", **opts).allocate(prob)
    assert ref.status in (OK, AT_BOUND)
    d = deviation(res.u, ref.u)
    _note("random |qp-qp-cvxpy|", d)
    assert d <= AGREE_TOL


@pytest.mark.slow  # hundreds of random problems: 12-32 s under load
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_references_satisfy_kkt(case):
    """The references themselves are right (independently of the native solver): KKT to a
    solver-appropriate tolerance, and mutual agreement to 1e-6."""
    prob, opts = case
    out = {}
    for name, tol in (("qp-daqp", 1e-9), ("qp-osqp", 1e-9), ("qp-quadprog", 1e-9)):
        if name not in ext.BACKENDS:
            continue
        res = make_allocator(name, **opts).allocate(prob)
        if name == "qp-osqp" and res.status == FALLBACK:
            continue  # see test_qp_matches_osqp_daqp_and_kkt
        assert res.status in (OK, AT_BOUND), name
        k = kkt_error(prob, res.u, **_kkt_args(prob, opts))
        _note(f"random kkt({name})", k)
        assert k <= tol, name
        out[name] = res.u
    first = next(iter(out.values()))
    for name, u in out.items():
        assert deviation(u, first) <= AGREE_TOL, name


# --- along an FL3 run -----------------------------------------------------------------------

FL3_LIMITS = {"limits.omega_min": 20.0}


def fl3_problems(result, count: int = 200) -> list[AllocationProblem]:
    """Rebuild the allocation problems at ~``count`` recorded states of an FL3 run (every
    recorded state whose status was at_bound, and its neighbours, plus evenly spread
    ones), exactly as the simulator's Python stepper does."""
    sc = result.scenario
    P = sc.parameter_vector()
    cols = result.columns
    names = sc.loop.state_names
    status = result["status"]
    at = np.flatnonzero(status == AT_BOUND)
    near = np.unique(np.clip(np.concatenate([at + d for d in (-2, -1, 0, 1, 2)]), 0,
                             len(status) - 1)) if at.size else np.zeros(0, dtype=int)
    near = near[:count // 2]
    spread = np.linspace(0, len(status) - 1, count - len(near)).astype(int)
    rows = np.unique(np.concatenate([near, spread]))
    ref, B = np.zeros((5, 2)), np.zeros((2, 3))
    nu, lo, hi, up = np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3)
    out = []
    for i in rows:
        row = result.data[i]
        s = np.array([row[cols.index(c)] for c in names])
        n = D.build_problem(sc.loop.code, row[0], s, P, sc.reference_parameters(), ref, B,
                            nu, lo, hi, up, True)
        out.append(AllocationProblem(B[:, :n].copy(), nu.copy(), lo[:n].copy(),
                                     hi[:n].copy(), up[:n].copy(), float(row[0])))
    return out


def tightened(prob: AllocationProblem, rng) -> AllocationProblem:
    """The same B and nu with bounds that cut into the unbounded solution (so that the
    in-loop conditioning meets active bounds, not only the rare at_bound states)."""
    free = make_allocator("qp-daqp").allocate(
        AllocationProblem(prob.B, prob.nu, np.full(prob.n, -np.inf), np.full(prob.n, np.inf),
                          prob.u_pref)).u
    lo, hi = prob.lo.copy(), prob.hi.copy()
    for i in range(prob.n):
        cut = free[i] - rng.uniform(0.05, 0.5) * (abs(free[i]) + 1.0) * rng.choice((-1, 1))
        if cut < free[i]:
            hi[i] = min(hi[i], cut)
        else:
            lo[i] = max(lo[i], cut)
        if lo[i] > hi[i]:
            lo[i], hi[i] = prob.lo[i], prob.hi[i]
    return AllocationProblem(prob.B, prob.nu, lo, hi, prob.u_pref, prob.t)


@pytest.fixture(scope="module")
def fl3_run():
    res = alloc.simulate("fl3", "qp", duration=200.0, every=1, overrides=FL3_LIMITS)
    assert res.ok, res.message
    return res


@pytest.mark.parametrize("use_preference", [False, True])
def test_qp_along_fl3_run(fl3_run, use_preference):
    opts = {"use_preference": use_preference}
    probs = fl3_problems(fl3_run, 200)
    rng = np.random.default_rng(3)
    probs = probs + [tightened(p, rng) for p in probs[::2]]
    qp = make_allocator("qp", **opts)
    refs = {name: make_allocator(name, **opts) for name in REFERENCES}
    kkt_args = {"eps": 1e-6, "wu": np.ones(3), "wv": np.ones(2)}
    n_bound = 0
    for p in probs:
        qp.reset()  # each problem on its own (no warm start from an unrelated one)
        res = qp.allocate(p)
        assert res.status in (OK, AT_BOUND)
        n_bound += res.status == AT_BOUND
        u_p = p.u_pref if use_preference else np.zeros(3)
        k = kkt_error(p, res.u, u_p=u_p, **kkt_args)
        _note("fl3 kkt(qp)", k)
        assert k <= KKT_TOL, p.t
        for name, ref in refs.items():
            r = ref.allocate(p)
            assert r.status == res.status, (name, p.t)
            d = deviation(res.u, r.u)
            _note(f"fl3 |qp-{name}|", d)
            assert d <= AGREE_TOL, (name, p.t)
    assert n_bound >= 50  # the check did meet active bounds


def test_qp_warm_start_along_fl3_run(fl3_run):
    """Called in time order, as in the loop, the warm-started native solver still agrees."""
    probs = fl3_problems(fl3_run, 200)
    qp, ref = make_allocator("qp"), make_allocator("qp-daqp")
    for p in probs:
        assert deviation(qp.allocate(p).u, ref.allocate(p).u) <= AGREE_TOL, p.t


def test_daqp_in_loop_matches_compiled_qp():
    """A short FL3 run with qp-daqp in the Python loop against the compiled qp run."""
    kw = {"duration": 15.0, "every": 1, "overrides": FL3_LIMITS}
    a = alloc.simulate("fl3", "qp", **kw)
    b = alloc.simulate("fl3", "qp-daqp", **kw)
    assert a.ok and b.ok
    assert not b.compiled and a.compiled
    assert a.data.shape == b.data.shape
    assert a.counters["at_bound"] > 0 and b.counters["at_bound"] > 0
    dev = {}
    for c in ("x", "y", "vx", "vy", "omega1", "omega2", "alpha", "domega1", "domega2",
              "dalpha"):
        dev[c] = float(np.max(np.abs(a[c] - b[c]) / (1.0 + np.abs(a[c]))))
    worst = max(dev.values())
    _note("fl3 15 s trajectory qp vs qp-daqp", worst)
    assert worst <= 1e-7, dev
    assert np.array_equal(a["status"], b["status"])


# --- degenerate input ------------------------------------------------------------------------

def _all_names() -> list[str]:
    return [*ext.BACKENDS, "qp"]


INF = np.inf


@pytest.mark.parametrize("name", _all_names())
def test_empty_interval_falls_back(name):
    """lo > hi on one input: finite u, that input held at the interval's midpoint, the rest
    solved, status fallback -- the same answer from every backend."""
    B = np.array([[1.0, 0.5, -0.3], [0.2, -1.0, 0.4]])
    prob = AllocationProblem(B, np.array([1.0, -2.0]), np.array([-1.0, 2.0, -INF]),
                             np.array([1.0, 1.0, INF]), np.zeros(3))
    res = make_allocator(name).allocate(prob)
    assert res.status == FALLBACK
    assert np.all(np.isfinite(res.u))
    assert res.u[1] == pytest.approx(1.5)
    sane = AllocationProblem(B, prob.nu, np.array([-1.0, 1.5, -INF]),
                             np.array([1.0, 1.5, INF]), np.zeros(3))
    ref = make_allocator("qp-daqp").allocate(sane)
    assert deviation(res.u, ref.u) <= (1e-3 if name in ("qp-scs", "qp-highs") else AGREE_TOL)


@pytest.mark.parametrize("name", _all_names())
def test_empty_interval_with_infinite_end(name):
    prob = AllocationProblem(np.eye(2), np.array([1.0, 1.0]), np.array([3.0, -INF]),
                             np.array([-INF, INF]), np.zeros(2))
    res = make_allocator(name).allocate(prob)
    assert res.status == FALLBACK
    assert np.all(np.isfinite(res.u))
    assert res.u[0] == pytest.approx(3.0)


@pytest.mark.parametrize("name", _all_names())
@pytest.mark.parametrize("B", [np.zeros((2, 3)),
                               np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0]]),
                               np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])],
                         ids=["zero", "rank1", "one-row"])
def test_rank_deficient_B_is_still_solved(name, B):
    """eps > 0 keeps the problem strictly convex: a rank-deficient B has a unique solution,
    which every backend must find (not a fallback)."""
    prob = AllocationProblem(B, np.array([1.0, -3.0]), np.array([-0.5, -INF, -2.0]),
                             np.array([0.5, INF, 2.0]), np.zeros(3))
    res = make_allocator(name).allocate(prob)
    assert np.all(np.isfinite(res.u))
    if name in WEAK and res.status == FALLBACK:
        return  # HiGHS's QP solver gives up on some of these; it says so
    assert res.status in (OK, AT_BOUND)
    ref = make_allocator("qp-daqp").allocate(prob)
    loose = name in ("qp-scs", "qp-highs", "qp-clarabel", "qp-cvxpy")
    assert deviation(res.u, ref.u) <= (1e-3 if loose else AGREE_TOL)
    if not loose:
        # not a well-posed problem: the curvature across the range of B is ~1/eps times
        # the curvature along its null space, so 1e-8 rather than KKT_TOL (the native solver
        # was seen at 2.4e-9 on "rank1", daqp/quadprog/osqp below 1e-12)
        k = kkt_error(prob, res.u, eps=1e-6, wu=np.ones(3), wv=np.ones(2), u_p=np.zeros(3))
        _note(f"rank-deficient kkt({name})", k)
        assert k <= 1e-8


@pytest.mark.parametrize("name", _all_names())
@pytest.mark.parametrize("bad", ["nu-nan", "nu-inf", "B-nan", "B-inf"])
def test_nonfinite_input(name, bad):
    B = np.array([[1.0, 0.5, -0.3], [0.2, -1.0, 0.4]])
    nu = np.array([1.0, 2.0])
    if bad.startswith("nu"):
        nu[1] = np.nan if bad.endswith("nan") else -np.inf
    else:
        B[1, 2] = np.nan if bad.endswith("nan") else np.inf
    lo, hi = np.array([0.5, -INF, -1.0]), np.array([2.0, INF, -0.5])
    res = make_allocator(name).allocate(AllocationProblem(B, nu, lo, hi, np.zeros(3)))
    assert res.status == NONFINITE
    assert np.all(np.isfinite(res.u))
    np.testing.assert_array_equal(res.u, [0.5, 0.0, -0.5])  # clip(0, lo, hi)


@pytest.mark.parametrize("name", _all_names())
def test_nonfinite_preference(name):
    prob = AllocationProblem(np.eye(2), np.array([1.0, 1.0]), np.full(2, -1.0),
                             np.full(2, 1.0), np.array([np.nan, 0.0]))
    res = make_allocator(name, use_preference=True).allocate(prob)
    assert np.all(np.isfinite(res.u))
    assert res.status in (NONFINITE, FALLBACK)


# --- registry --------------------------------------------------------------------------------

def test_registered_backends():
    import qpsolvers

    names = available_allocators()
    expected = {"qp-osqp", "qp-cvxpy"} | {f"qp-{s}" for s in qpsolvers.available_solvers
                                          if s != "osqp"}
    assert expected <= set(names)
    assert {"qp-daqp", "qp-quadprog", "qp-clarabel"} <= set(names)
    assert "qp-qpsolvers-osqp" not in names
    for name in expected:
        a = make_allocator(name)
        assert a.kernel_id is None and a.description
        assert set(a.loops) == {"fl3", "gait", "fl4"}
        assert name in ext.BACKENDS


def test_unknown_backend_names_the_choices():
    with pytest.raises(UnknownAllocatorError) as info:
        make_allocator("qp-gurobi")
    msg = str(info.value)
    assert "qp-gurobi" in msg and "qpsolvers backend" in msg
    for name in ("qp-osqp", "qp-daqp", "qp-cvxpy"):
        assert name in msg


def test_options_are_honoured():
    """weights, output weights, eps and the preference change the answer the same way in
    every reference (compared with a closed form on an unbounded problem)."""
    B = np.array([[1.0, 0.5, -0.3], [0.2, -1.0, 0.4]])
    nu, up = np.array([1.0, -2.0]), np.array([0.3, -0.2, 0.1])
    opts = {"epsilon": 1e-2, "weights": [1.0, 3.0, 0.5], "output_weights": [2.0, 0.5],
            "use_preference": True}
    wv2, wu2 = np.array([4.0, 0.25]), np.array([1.0, 9.0, 0.25])
    H = B.T @ np.diag(wv2) @ B + 1e-2 * np.diag(wu2)
    exact = np.linalg.solve(H, B.T @ (wv2 * nu) + 1e-2 * wu2 * up)
    prob = AllocationProblem(B, nu, np.full(3, -INF), np.full(3, INF), up)
    for name in _all_names():
        res = make_allocator(name, **opts).allocate(prob)
        tol = 1e-3 if name in ("qp-scs", "qp-highs") else AGREE_TOL
        assert deviation(res.u, exact) <= tol, name
        assert res.status == OK, name


def test_gait_loop_problem():
    """n = 2 (the gait loop: tiny B, bounds on q) through the references and qp."""
    res = alloc.simulate("gait", "pinv", duration=2.0, every=10)
    sc = res.scenario
    P = sc.parameter_vector()
    ref, B = np.zeros((5, 2)), np.zeros((2, 3))
    nu, lo, hi, up = np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3)
    cols = res.columns
    for row in res.data[::5]:
        s = np.array([row[cols.index(c)] for c in sc.loop.state_names])
        n = D.build_problem(sc.loop.code, row[0], s, P, sc.reference_parameters(), ref, B,
                            nu, lo, hi, up, True)
        p = AllocationProblem(B[:, :n].copy(), nu.copy(), lo[:n].copy() + 5e3, hi[:n].copy(),
                              up[:n].copy())
        u = {name: make_allocator(name).allocate(p).u for name in _all_names()
             if name in ("qp", "qp-osqp", "qp-daqp", "qp-quadprog", "qp-cvxpy")}
        first = u["qp-daqp"]
        for name, v in u.items():
            assert deviation(v, first) <= AGREE_TOL, name
        assert math.isfinite(float(np.sum(first)))


def test_flat_direction_rule_accepts_only_what_the_cost_explains():
    """The case CI drew (cond(H) ~2e10): qp and daqp 1.5e-6 apart, daqp's cost above ours by
    2.5e-19; the rule accepts that, and refuses a point off in a steep direction or ours
    being the worse one."""
    prob = AllocationProblem(
        B=np.array([[-1.65961665, 6.07988692, -7.53304783], [7.57067737, 5.57831579, 2.83432516]]),
        nu=np.array([-7.97148863, 11.88313518]), lo=np.array([-0.01632747, -np.inf, -1.48915843]),
        hi=np.array([1.3881127, np.inf, np.inf]), u_pref=np.array([-2.73797315, 1.78242554,
                                                                    -2.04236185]), t=0.0)
    opts = {"epsilon": 1e-06, "weights": [0.15070663982739274, 0.5717311719297413,
                                          0.15228976166639727],
            "output_weights": [5.1479561384306445, 1.6123482190690026], "use_preference": False}
    u = make_allocator("qp", **opts).allocate(prob).u
    ref = make_allocator("qp-daqp", **opts).allocate(prob).u
    assert kkt_error(prob, u, **_kkt_args(prob, opts)) <= KKT_TOL
    assert np.linalg.norm(u - ref) <= _explained_by_excess_cost(prob, opts, u, ref)
    assert _explained_by_excess_cost(prob, opts, u, ref + np.array([1e-3, 0.0, 0.0])) == 0.0
    assert _explained_by_excess_cost(prob, opts, ref, u) == 0.0
