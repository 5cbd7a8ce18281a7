"""ns per solve on the wls-alloc regression set (1000 cases, 4 x 6), every solver side by side.

    nice python benchmarks/bench_allocation.py [--cases K] [--reps R] [--passes P]

Run by hand, not by CI (about 1-4 min on a shared 2-core machine). The cases are
``tests/data/wls_alloc/cases.npz`` mapped onto tiltalloc's form exactly as
``tests/test_wls_conformance.py`` maps them (its functions are imported, not copied). In one
run, on the same cases:

1. ``qp`` through :func:`tiltalloc.allocate_many`, one compiled loop over a stack of R copies
   of one case (every input stacked, B too, so no problem shares anything): ns per solve is
   the slope ``(t(2R) - t(R)) / R`` (each ``t`` the best of 3), so the fixed cost of the
   Python call cancels and what is left is what a solve costs inside the loop (plus
   ``allocate_many``'s per-problem input handling: its checks, one compiled pass). Median
   and p95 over the cases. Also, for comparison with 2. on the same footing, the kernel
   loop alone: ``general.solve_many`` called directly on the same stacks (no input
   handling), as ``baseline_many`` is.
   - cold: from the case's ``u0`` with an empty working set (as the C harness does);
   - warm: from the case's own optimal solution and working set (the optimum found by the
     cold solve), i.e. the steady state of a loop whose problem did not change.
2. A plain numba baseline written here: Härkegård's active-set iteration, the normal equations
   ``H = B^T W_v^2 B + eps W_u^2`` formed per problem, and on each working set the free block
   re-factorised by ``np.linalg.cholesky`` (then two hand-written triangular solves), as a
   plain port would write it; timed by the same slope over the same stacks, cold and warm.

The runners of 1. and 2. take turns case by case, and the whole measurement is repeated P
times (``--passes``, default 3): each case's time is its median over the passes, and each
pass's own medians and ratio are printed too, so that a ratio that holds only in a quiet
moment of the (shared, noisy) machine shows up as such.
3. daqp, quadprog and OSQP through ``qpsolvers.solve_qp``: per call, Python overhead
   included (best of 3 calls per case; 1 for OSQP; ``P = A^T A`` and ``q`` formed outside
   the timed call), library default tolerances, and OSQP
   also at the tight settings of tiltalloc's ``qp-osqp`` backend.

Every solver's answer is checked against the exact optimum (the test's working-set
enumeration) and printed beside its time. For context, wls-alloc reports (own machine, Rust
``no_std`` incremental QR, cold, f32) a 511 ns median / 728 ns p95, and 1200 ns / 1454 ns for
the C incremental QR.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_wls_conformance import (  # noqa: E402
    DATA,
    enumerate_working_sets,
    least_squares_form,
    upstream_gamma,
)

UPSTREAM = {"Rust wls-alloc (incr. QR)": (511, 728), "C ActiveSetCtlAlloc (incr. QR)": (1200, 1454),
            "C ActiveSetCtlAlloc (QR_NAIVE)": (1541, 2321)}

# the settings of tiltalloc's qp-osqp backend (alloc/allocators/osqp_.py), written out here
OSQP_TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "sigma": 1e-12,
              "delta": 1e-12, "polish_refine_iter": 50, "max_iter": 20_000, "verbose": False}


def load_cases(k: int | None = None) -> dict:
    """The cases in tiltalloc's form (float64), plus A, b of the least-squares form."""
    with np.load(DATA) as z:
        case = {key: z[key] for key in z.files}
    gamma, wu_n = upstream_gamma(case["G"], case["wv"], case["wu"])
    A, b = least_squares_form(case, gamma, wu_n)
    p = {"B": case["G"].astype(float), "nu": case["v"].astype(float),
         "lo": case["lb"].astype(float), "hi": case["ub"].astype(float),
         "weights": wu_n.astype(float), "output_weights": case["wv"].astype(float),
         "epsilon": gamma.astype(float) ** 2, "u_pref": case["up"].astype(float),
         "u0": case["u0"].astype(float), "A": A, "b": b, "c_ref": case["c_ref_us"].astype(float)}
    if k is not None:
        p = {key: v[:k] for key, v in p.items()}
    return p


# --- the plain baseline -----------------------------------------------------------------------

@njit(cache=True)
def _baseline_solve(B, nu, wv, wu, eps, up, lo, hi, u, ws, max_iter):
    """Härkegård's active set on one problem; u, ws updated in place; returns iterations.

    ws: -1 at lo, 0 free, +1 at hi. Normal equations formed here, the free block
    re-factorised by Cholesky on every working set.
    """
    m, n = B.shape
    H = np.empty((n, n))
    c = np.empty(n)
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += B[k, i] * wv[k] * wv[k] * B[k, j]
            H[i, j] = s
        H[i, i] += eps * wu[i] * wu[i]
        s = 0.0
        for k in range(m):
            s += B[k, i] * wv[k] * wv[k] * nu[k]
        c[i] = s + eps * wu[i] * wu[i] * up[i]
    for i in range(n):
        if ws[i] < 0:
            u[i] = lo[i]
        elif ws[i] > 0:
            u[i] = hi[i]
    g = np.empty(n)
    p = np.zeros(n)
    free = np.empty(n, np.int64)
    for it in range(max_iter):
        for i in range(n):  # g = c - H u: the descent direction's right-hand side
            s = c[i]
            for j in range(n):
                s -= H[i, j] * u[j]
            g[i] = s
        nf = 0
        for i in range(n):
            if ws[i] == 0:
                free[nf] = i
                nf += 1
        p[:] = 0.0
        if nf > 0:
            Hf = np.empty((nf, nf))
            for a in range(nf):
                for bb in range(nf):
                    Hf[a, bb] = H[free[a], free[bb]]
            L = np.linalg.cholesky(Hf)
            y = np.empty(nf)
            for a in range(nf):
                s = g[free[a]]
                for bb in range(a):
                    s -= L[a, bb] * y[bb]
                y[a] = s / L[a, a]
            for a in range(nf - 1, -1, -1):
                s = y[a]
                for bb in range(a + 1, nf):
                    s -= L[bb, a] * p[free[bb]]
                p[free[a]] = s / L[a, a]
        feasible = True
        for a in range(nf):
            i = free[a]
            if u[i] + p[i] < lo[i] or u[i] + p[i] > hi[i]:
                feasible = False
                break
        if feasible:
            for a in range(nf):
                u[free[a]] += p[free[a]]
            worst, iw = -1e-10, -1  # rounding-level negatives are zero
            for i in range(n):
                if ws[i] != 0:
                    s = c[i]
                    for j in range(n):
                        s -= H[i, j] * u[j]
                    lam = ws[i] * s  # multiplier of the active bound (>= 0 at the optimum)
                    if lam < worst:
                        worst, iw = lam, i
            if iw < 0:
                return it + 1
            ws[iw] = 0
        else:
            alpha, ib, side = 1.0, -1, 0
            for a in range(nf):
                i = free[a]
                if p[i] < 0.0 and (lo[i] - u[i]) / p[i] < alpha:
                    alpha, ib, side = (lo[i] - u[i]) / p[i], i, -1
                elif p[i] > 0.0 and (hi[i] - u[i]) / p[i] < alpha:
                    alpha, ib, side = (hi[i] - u[i]) / p[i], i, 1
            for a in range(nf):
                u[free[a]] += alpha * p[free[a]]
            ws[ib] = side
            u[ib] = lo[ib] if side < 0 else hi[ib]
    return max_iter


@njit(cache=True)
def baseline_many(B, nu, wv, wu, eps, up, lo, hi, u0, ws0, max_iter):
    """The baseline over stacked problems (leading axis); returns u, ws, iterations."""
    N = nu.shape[0]
    U = u0.copy()
    W = ws0.copy()
    iters = np.empty(N, np.int64)
    for k in range(N):
        iters[k] = _baseline_solve(B[k], nu[k], wv[k], wu[k], eps[k], up[k], lo[k], hi[k],
                                   U[k], W[k], max_iter)
    return U, W, iters


# --- timing -----------------------------------------------------------------------------------

def _best(f, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter_ns()
        f()
        best = min(best, time.perf_counter_ns() - t)
    return best


def per_case_ns(runners: dict, n_cases: int, reps: int) -> dict[str, np.ndarray]:
    """ns per solve of each case for each runner: the slope (t(2R) - t(R)) / R.

    ``runners`` maps a name to ``(run, stack)``; ``run(stack(k, R))`` solves R copies of
    case k. The runners take turns case by case, so a change of load on the shared machine
    falls on all of them alike.
    """
    out = {name: np.empty(n_cases) for name in runners}
    for k in range(n_cases):
        for name, (run, stack) in runners.items():
            a1, a2 = stack(k, reps), stack(k, 2 * reps)
            out[name][k] = (_best(lambda a2=a2, run=run: run(a2))
                            - _best(lambda a1=a1, run=run: run(a1))) / reps
    return out


def _rep(a: np.ndarray, k: int, r: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(a[k], (r, *a.shape[1:])))


def qp_runner(p: dict, warm: tuple | None):
    """tiltalloc qp via allocate_many: (run, stack) and one solve of the whole set."""
    import tiltalloc

    keys = ("B", "nu", "lo", "hi", "weights", "output_weights", "epsilon", "u_pref", "u0")

    def stack(k, r):
        a = {key: _rep(p[key], k, r) for key in keys}
        if warm is not None:
            a["u0"], a["working_set"] = _rep(warm[0], k, r), _rep(warm[1], k, r)
        return a

    def run(a):
        rest = {key: v for key, v in a.items() if key not in ("B", "nu", "lo", "hi")}
        return tiltalloc.allocate_many(a["B"], a["nu"], a["lo"], a["hi"], method="qp", **rest)

    full = run({key: p[key] for key in keys} | (
        {} if warm is None else {"u0": warm[0], "working_set": warm[1]}))
    return (run, stack), full


def kernel_runner(p: dict, warm: tuple | None):
    """tiltalloc qp's compiled loop (``general.solve_many``) called directly on the stacks
    that :func:`qp_runner` passes to ``allocate_many`` (checked there; not here)."""
    from tiltalloc.alloc.allocators import api
    from tiltalloc.alloc.allocators import general as G

    (_, stack), _ = qp_runner(p, warm)

    def prepared(k, r):
        a = stack(k, r)
        P = api._prepare(a["B"], a["nu"], a["lo"], a["hi"], "qp", a["weights"],
                         a["output_weights"], a["epsilon"], a["u_pref"], a["u0"], None, None,
                         a.get("working_set"), True)
        return P, G.workspace(P.m, P.n)

    def run(Pw):
        P, (A, T, ir, vec, perm) = Pw
        U = np.zeros((P.N, P.n))
        st = np.zeros(P.N, np.int64)
        it = np.zeros(P.N, np.int64)
        wo = np.zeros((P.N, P.n), np.int64)
        G.solve_many(api.COMPILED_METHODS["qp"], P.m, P.n, P.B, P.nu, P.lo, P.hi, P.wu, P.wv,
                     P.eps, P.up, P.use_pref, P.u0, P.have_u0, P.wset, G.RANK_TOL, G.MAX_ITER,
                     A, T, ir, vec, perm, U, st, it, wo)
        return U

    return run, prepared


def baseline_runner(p: dict, warm: tuple | None):
    """The numba baseline: (run, stack) and one solve of the whole set (u, ws, iterations)."""
    n = p["B"].shape[2]
    N = len(p["nu"])
    u0 = p["u0"] if warm is None else warm[0]
    ws0 = np.zeros((N, n), np.int64) if warm is None else warm[1].astype(np.int64)
    keys = ("B", "nu", "output_weights", "weights", "epsilon", "u_pref", "lo", "hi")

    def stack(k, r):
        return [_rep(p[key], k, r) for key in keys] + [_rep(u0, k, r), _rep(ws0, k, r)]

    def run(a):
        return baseline_many(*a, 100)

    full = run([p[key] for key in keys] + [u0, ws0])
    return (run, stack), full


def bench_qpsolvers(p: dict, solver: str, repeats: int = 3,
                    **settings) -> tuple[np.ndarray, np.ndarray]:
    """ns per ``qpsolvers.solve_qp`` call (best of ``repeats`` per case) and the solutions."""
    from qpsolvers import solve_qp

    N, n = p["u0"].shape
    ns, U = np.empty(N), np.full((N, n), np.nan)
    for k in range(N):
        A, b = p["A"][k], p["b"][k]
        P, q = A.T @ A, -(A.T @ b)
        lo, hi = p["lo"][k], p["hi"][k]
        box = {}

        def call(P=P, q=q, lo=lo, hi=hi, box=box):
            box["x"] = solve_qp(P, q, lb=lo, ub=hi, solver=solver, **settings)

        ns[k] = _best(call, repeats)
        if box["x"] is not None:
            U[k] = box["x"]
    return ns, U


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


# --- the table --------------------------------------------------------------------------------

def _row(name: str, ns: np.ndarray, err: float | None, ref: float, note: str = "") -> str:
    med, p95 = np.median(ns), np.percentile(ns, 95)
    e = "" if err is None else f"{err:9.1e}"
    return f"  {name:<38} {med:9.0f} {p95:9.0f} {med / ref:8.2f}x {e:>9}  {note}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=None, help="first K cases only (default all)")
    ap.add_argument("--reps", type=int, default=64, help="copies R per case (default 64)")
    ap.add_argument("--passes", type=int, default=3,
                    help="repetitions P of the compiled-loop timing (default 3)")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    p = load_cases(a.cases)
    N = len(p["nu"])
    exact = enumerate_working_sets(p["A"], p["b"], p["lo"], p["hi"])[0]

    def err(U):
        return float(np.abs(np.asarray(U) - exact).max())

    qp_c, full_c = qp_runner(p, None)
    warm = (full_c.u, full_c.working_set)  # the optimum and its working set, from qp itself
    qp_w, full_w = qp_runner(p, warm)
    bl_c, (Ub, _, ib) = baseline_runner(p, None)
    bl_w, (Ubw, _, ibw) = baseline_runner(p, warm)
    runners = {"qp_c": qp_c, "bl_c": bl_c, "qp_w": qp_w, "bl_w": bl_w,
               "k_c": kernel_runner(p, None), "k_w": kernel_runner(p, warm)}
    passes = [per_case_ns(runners, N, a.reps) for _ in range(max(1, a.passes))]
    t = {name: np.median([q[name] for q in passes], axis=0) for name in runners}
    t_qp_c, t_bl_c, t_qp_w, t_bl_w = t["qp_c"], t["bl_c"], t["qp_w"], t["bl_w"]
    libs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s in ("daqp", "quadprog"):
            libs[f"{s} (defaults)"] = bench_qpsolvers(p, s)
        # OSQP: ~2 ms a call, so one call per case; its defaults stop far from the optimum
        # on these problems (cond(H) up to ~2.5e5), hence also the tight settings that
        # tiltalloc's qp-osqp backend uses
        with _quiet_stdout():  # OSQP's C code prints "Polishing not needed" regardless
            libs["osqp (defaults)"] = bench_qpsolvers(p, "osqp", 1, verbose=False)
            libs["osqp (tight: eps 1e-10, polished)"] = bench_qpsolvers(p, "osqp", 1,
                                                                         **OSQP_TIGHT)

    ref = float(np.median(t_bl_c))
    print(f"wls-alloc regression set: {N} cases, 4 objectives x 6 inputs; R = {a.reps} copies "
          "per case; ns per solve, median and p95 over the cases")
    print(f"  {'solver':<38} {'median':>9} {'p95':>9} {'/base':>9} {'max|du|':>9}  "
          "(max|du|: max abs error vs the exact optimum, all cases)")
    print("  -- one compiled loop (allocate_many / numba), ns per solve inside the loop")
    ok_c = np.isin(full_c.status, (0, 1)).all()
    print(_row("tiltalloc qp, cold (u0, empty set)", t_qp_c, err(full_c.u), ref,
               f"iters mean {full_c.iterations.mean():.2f}" + ("" if ok_c else " STATUS!")))
    print(_row("tiltalloc qp, warm (own optimum + set)", t_qp_w, err(full_w.u), ref,
               f"iters mean {full_w.iterations.mean():.2f}"))
    print(_row("qp kernel loop alone, cold", t["k_c"], None, ref, "general.solve_many, "
               "no input handling"))
    print(_row("qp kernel loop alone, warm", t["k_w"], None, ref))
    print(_row("baseline: active set + Cholesky, cold", t_bl_c, err(Ub), ref,
               f"iters mean {ib.mean():.2f}"))
    print(_row("baseline: active set + Cholesky, warm", t_bl_w, err(Ubw), ref,
               f"iters mean {ibw.mean():.2f}"))
    print("  -- qpsolvers.solve_qp, per call, Python overhead included")
    for s, (ns, U) in libs.items():
        solved = ~np.isnan(U).any(axis=1)
        e = float(np.abs(U[solved] - exact[solved]).max()) if solved.any() else None
        print(_row(s, ns, e, ref,
                   "" if solved.all() else f"{int((~solved).sum())} failed (not in max|du|)"))
    print("  -- reported by wls-alloc on its own machine (cold, f32; not measured here)")
    for name, (med, p95) in UPSTREAM.items():
        print(f"  {name:<38} {med:9.0f} {p95:9.0f}")
    print(f"each of the {len(passes)} passes (median / p95 ns over the cases; ratio of medians):")
    for i, q in enumerate(passes):
        line = "  ".join(f"{lab} {np.median(q[k]):.0f}/{np.percentile(q[k], 95):.0f}"
                         for lab, k in (("qp cold", "qp_c"), ("base cold", "bl_c"),
                                        ("qp warm", "qp_w"), ("base warm", "bl_w")))
        base = np.median(q["bl_c"])
        print(f"  pass {i + 1}: {line}  qp/base cold {np.median(q['qp_c']) / base:.2f} "
              f"(kernel loop {np.median(q['k_c']) / base:.2f})")
    ratio = np.median(t_qp_c) / ref
    print(f"qp cold / baseline cold (medians): {ratio:.2f} (target <= 0.5); "
          f"per case, median of ratios {np.median(t_qp_c / t_bl_c):.2f}")
    print(f"qp cold vs C reference: max|du| = {np.abs(full_c.u - p['c_ref']).max():.2e}; "
          f"baseline vs qp: {np.abs(Ub - full_c.u).max():.2e}; "
          f"run took {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
