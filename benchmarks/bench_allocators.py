"""Time per allocation of the same in-loop problems, every method side by side, as ratios.

    python benchmarks/bench_allocators.py [--problems N] [--quick]

Run by hand, not by CI.  The problems are the ones the FL3 loop poses (sampled from one run
of FL3 + qp with ``limits.omega_min = 20``, all the states where a bound was active and
evenly spread ones), so the numbers are for the problem that matters here, and every method
is timed on the same problems in the same process:

1. ``qp`` and ``pinv`` inside a compiled micro-loop calling
   :func:`tiltalloc.alloc.allocators.kernel.allocate` over the sampled problems (what the
   simulator's hot path pays), the median over repeats of the mean time per solve;
2. every allocator's Python ``.allocate()`` call, one problem at a time (the median of the
   single-call times): the native ones pay the same call overhead as the library ones,
   which shows how much of a library's time is the solver and how much is Python;
3. the simulator: FL3 + pinv and FL3 + qp in the compiled loop, FL3 with a plain-Python
   numpy ``lstsq`` allocator and with ``qp-daqp`` in the Python loop, steps per second.

Ratios are against ``qp`` measured in the same run.  The machine is shared: each timing is
the best (section 3) or median (sections 1-2) of a few repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
from numba import njit

from tiltalloc import alloc
from tiltalloc.alloc.allocators import kernel as K
from tiltalloc.alloc.allocators import library as ext
from tiltalloc.alloc.allocators.base import (
    AT_BOUND,
    OK,
    AllocationProblem,
    AllocationResult,
    Allocator,
    available_allocators,
    make_allocator,
)
from tiltalloc.alloc.loops import dispatch as D

LIMITS = {"limits.omega_min": 20.0}


@njit(cache=True)
def _kernel_loop(method, n, Bs, nus, los, his, ups, AP, ws, iws, u, reps):
    """Solve every sampled problem ``reps`` times through the compiled dispatcher."""
    acc = 0.0
    for _ in range(reps):
        for i in range(Bs.shape[0]):
            K.allocate(method, n, Bs[i], nus[i], los[i], his[i], ups[i], AP, ws, iws, u)
            acc += u[0]
    return acc


def sample_problems(count: int) -> tuple[list[AllocationProblem], dict]:
    """In-loop FL3 problems at ``count`` recorded states (active bounds included)."""
    res = alloc.simulate("fl3", "qp", duration=200.0, every=1, overrides=LIMITS)
    sc = res.scenario
    P = sc.parameter_vector()
    cols = res.columns
    status = res["status"]
    at = np.flatnonzero(status == AT_BOUND)
    rows = np.unique(np.concatenate([at, np.linspace(0, len(status) - 1,
                                                     max(count - len(at), 2)).astype(int)]))
    ref, B = np.zeros((5, 2)), np.zeros((2, 3))
    nu, lo, hi, up = np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3)
    probs = []
    for i in rows:
        row = res.data[i]
        s = np.array([row[cols.index(c)] for c in sc.loop.state_names])
        n = D.build_problem(sc.loop.code, row[0], s, P, sc.reference_parameters(), ref, B,
                            nu, lo, hi, up, True)
        probs.append(AllocationProblem(B[:, :n].copy(), nu.copy(), lo[:n].copy(),
                                       hi[:n].copy(), up[:n].copy(), float(row[0])))
    return probs, {"at_bound_rows": int(at.size), "rows": len(rows)}


def time_kernel(name: str, probs: list[AllocationProblem], repeats: int = 7) -> float:
    """Median over repeats of the mean seconds per solve in the compiled micro-loop."""
    a = make_allocator(name)
    Bs = np.stack([np.pad(p.B, ((0, 0), (0, 3 - p.n))) for p in probs])
    nus = np.stack([p.nu for p in probs])
    los, his, ups = (np.stack([np.pad(getattr(p, k), (0, 3 - p.n)) for p in probs])
                     for k in ("lo", "hi", "u_pref"))
    AP = a.parameters()
    ws, iws, u = np.zeros(64), np.zeros(K.N_IWORK, dtype=np.int64), np.zeros(3)
    n = probs[0].n
    _kernel_loop(int(a.kernel_id), n, Bs, nus, los, his, ups, AP, ws, iws, u, 1)  # compile
    reps = 1
    while True:  # at least ~20 ms per timing
        t = time.perf_counter()
        _kernel_loop(int(a.kernel_id), n, Bs, nus, los, his, ups, AP, ws, iws, u, reps)
        if time.perf_counter() - t > 0.02:
            break
        reps *= 4
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        _kernel_loop(int(a.kernel_id), n, Bs, nus, los, his, ups, AP, ws, iws, u, reps)
        times.append((time.perf_counter() - t) / (reps * len(probs)))
    return statistics.median(times)


def time_python(name: str, probs: list[AllocationProblem]) -> tuple[float, int]:
    """Median seconds of one ``.allocate()`` call, and how many calls fell back."""
    a = make_allocator(name)
    for p in probs[:3]:
        a.allocate(p)  # warm up (imports, first setup, compiled-model cache)
    a.reset()
    times, bad = [], 0
    for p in probs:
        t = time.perf_counter()
        r = a.allocate(p)
        times.append(time.perf_counter() - t)
        bad += r.status not in (OK, AT_BOUND)
    return statistics.median(times), bad


class NumpyLstsq(Allocator):
    """What a user writes first: ``numpy.linalg.lstsq``, limits ignored."""

    name = "numpy-lstsq"
    description = "plain-Python numpy lstsq (user method)"

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        u = np.linalg.lstsq(problem.B, problem.nu, rcond=None)[0]
        return AllocationResult(u, OK)


def steps_per_second(allocator, duration: float, repeats: int = 3) -> float:
    best = 0.0
    for _ in range(repeats):
        r = alloc.simulate("fl3", allocator, duration=duration, overrides=LIMITS)
        assert r.ok, r.message
        best = max(best, r.steps_per_second)
    return best


def fmt_time(s: float) -> str:
    if s < 1e-6:
        return f"{s * 1e9:8.1f} ns"
    if s < 1e-3:
        return f"{s * 1e6:8.2f} us"
    return f"{s * 1e3:8.2f} ms"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="fewer problems, shorter runs")
    args = ap.parse_args(argv)
    n_probs = 100 if args.quick else args.problems
    warnings.simplefilter("ignore")

    probs, info = sample_problems(n_probs)
    qp = make_allocator("qp")
    active = [p for p in probs if qp.allocate(p).status == AT_BOUND]
    print(f"{len(probs)} FL3 in-loop problems (omega_min = 20): {len(active)} with an active "
          f"bound at the solution")

    t_qp_k = time_kernel("qp", probs)
    t_pinv_k = time_kernel("pinv", probs)
    rows = [("qp", t_qp_k), ("pinv", t_pinv_k)]
    if active:
        rows.append((f"qp, active only ({len(active)})", time_kernel("qp", active)))
    print("\n1. compiled micro-loop over kernel.allocate (time per solve)")
    print(f"   {'method':26s} {'time':>11s}   ratio to qp")
    for name, t in rows:
        print(f"   {name:26s} {fmt_time(t)}   {t / t_qp_k:8.2f}")

    print("\n2. Python .allocate() per call (median), same problems")
    print(f"   {'method':14s} {'time':>11s}   {'/ qp call':>9s}   {'/ qp kernel':>11s}   "
          "fallbacks")
    names = ["qp", "pinv"] + [n for n in ext.BACKENDS if n in available_allocators()]
    t_qp_py = None
    for name in names:
        sub = probs if name != "qp-cvxpy" else probs[:min(len(probs), 100)]
        t, bad = time_python(name, sub)
        if name == "qp":
            t_qp_py = t
        print(f"   {name:14s} {fmt_time(t)}   {t / t_qp_py:9.1f}   {t / t_qp_k:11.0f}   "
              f"{bad}")

    dur = 200.0 if args.quick else 2000.0
    py_dur = 5.0 if args.quick else 20.0
    sps_pinv = steps_per_second("pinv", dur)
    sps_qp = steps_per_second("qp", dur)
    sps_user = steps_per_second(NumpyLstsq(), py_dur, repeats=1)
    sps_daqp = steps_per_second("qp-daqp", py_dur / 4, repeats=1)
    print("\n3. simulator, FL3 with omega_min = 20 (ode3, 3 allocations per step)")
    print(f"   {'loop':34s} {'steps/s':>12s}   ratio to FL3+qp")
    for label, v in ((f"FL3+pinv compiled ({dur:g} s)", sps_pinv),
                     (f"FL3+qp compiled ({dur:g} s)", sps_qp),
                     (f"FL3+numpy lstsq, Python ({py_dur:g} s)", sps_user),
                     (f"FL3+qp-daqp, Python ({py_dur / 4:g} s)", sps_daqp)):
        print(f"   {label:34s} {v:12,.0f}   {v / sps_qp:8.4f}")
    print(f"\n   a plain-Python allocator runs the same loop {sps_qp / sps_user:,.0f}x slower "
          f"than FL3+qp compiled (Python per-stage overhead, not the solve)")
    target = 0.75e6
    print(f"   FL3+qp: {sps_qp / 1e6:.2f} M steps/s "
          f"({'meets' if sps_qp >= target else 'misses'} the 0.75 M steps/s target)")


if __name__ == "__main__":
    main()
