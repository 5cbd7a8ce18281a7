"""The Floquet analysis of the tilt-rotor orbit, warm, side by side with its own pieces.

    python benchmarks/bench_floquet.py [--runs N] [--allocator NAME]

Run by hand, not by CI.  After one untimed call (numba's cache loaded, the kernels
dispatched), each run times, interleaved on this shared machine:

- ``floquet_analysis("tiltrotor")``: transient, shooting, monodromy, labelled multipliers
  (issue 23, item 7: under 2 s warm);
- the compiled simulator's run of the same scenario over one period (``sim.duration`` =
  2 pi s), as the unit the analysis is measured in;
- one period of the monodromy by the adaptive route it replaced (``solve_ivp`` on the 20 +
  400 variational equations, DOP853 at rtol 1e-11) -- with ``--adaptive`` only: it takes
  a minute or more.

Printed: the median wall time over ``N`` runs (min-max), and the ratios.

``--whole-gain SCENARIO`` (planar, e.g. ``fl3``, or 3-D, e.g. ``tiltrotor``) times instead,
interleaved: the whole-input gain margins of every actuator (``whole_input_gains``: moved
orbits warm-started, coarse), the rest of ``orbit_margins`` without them (no simulations),
and one cold ``floquet_analysis`` (the shooting from the scenario's start that the first
version of the whole-input margin repeated at every g); per warm moved orbit against one
cold shooting.

``--monodromy SCENARIO`` times one periodic loop's monodromy as the margins' gain scan takes
it (``OrbitLinearisation.monodromy``, its sub-step exponents and exponentials as stacks),
interleaved with the per-sub-step loop it replaced (kept here: Magnus exponent, 18-term
Taylor exponential and product one sub-step at a time), at the gains ``--gains`` on input 0
and on the last input; printed: the stacked time, the loop's with BLAS free to use its
threads and on one thread (as the stacked one runs), the ratios, and the difference of the
counted multipliers' radius.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--allocator", default="pinv")
    ap.add_argument("--adaptive", action="store_true")
    ap.add_argument("--whole-gain", metavar="SCENARIO")
    ap.add_argument("--monodromy", metavar="SCENARIO")
    ap.add_argument("--gains", default="1,10,100,1000")
    args = ap.parse_args()
    if args.monodromy:
        return _monodromy(args.monodromy, args.allocator, args.runs,
                          [float(g) for g in args.gains.split(",")])
    if args.whole_gain:
        return _whole_gain(args.whole_gain, args.allocator, args.runs)

    import numpy as np
    from scipy.integrate import solve_ivp

    from tiltalloc.alloc.scenario import load_scenario
    from tiltalloc.alloc.simulator import simulate
    from tiltalloc.analysis.floquet import field_jacobian, floquet_analysis

    one_period = load_scenario("tiltrotor", [f"allocator.name={args.allocator}",
                                             f"sim.duration={2 * math.pi!r}"])
    res = floquet_analysis("tiltrotor", args.allocator)  # warm-up, untimed
    simulate(one_period)
    fl, sim = [], []
    for _ in range(args.runs):
        fl.append(_time(lambda: floquet_analysis("tiltrotor", args.allocator)))
        sim.append(_time(lambda: simulate(one_period)))
    f_med, s_med = statistics.median(fl), statistics.median(sim)
    print(f"tiltrotor + {args.allocator}, {args.runs} runs, median (min-max):")
    print(f"  floquet_analysis        {f_med:7.3f} s ({min(fl):.3f}-{max(fl):.3f})   "
          f"target < 2 s: {'met' if f_med < 2.0 else 'NOT met'}")
    print(f"  simulate, one period    {s_med:7.3f} s ({min(sim):.3f}-{max(sim):.3f})   "
          f"analysis / run = {f_med / s_med:.1f}")
    if args.adaptive:
        sysm = res.system
        n = sysm.n
        x0 = res.orbit_start

        def rhs(t, z):
            J = field_jacobian(sysm.field, t, z[:n], sysm.scale)
            return np.concatenate([sysm.frozen_field(t, z[:n]),
                                   (J @ z[n:].reshape(n, n)).ravel()])

        sc = sysm.scale
        atol = np.concatenate([1e-11 * sc, (1e-11 * sc[:, None] / sc[None, :]).ravel()])
        ad = _time(lambda: solve_ivp(rhs, (0.0, res.period),
                                     np.concatenate([x0, np.eye(n).ravel()]),
                                     method="DOP853", rtol=1e-11, atol=atol))
        print(f"  adaptive variational    {ad:7.3f} s (one run)   "
              f"adaptive / floquet_analysis = {ad / f_med:.1f}")


def _whole_gain(name: str, allocator: str, runs: int) -> None:
    from tiltalloc.analysis.floquet import floquet_analysis
    from tiltalloc.analysis.floquet_margins import input_names, orbit_margins, whole_input_gains

    res = floquet_analysis(name, allocator)  # warm-up, untimed
    m = len(input_names(res.system))
    shootings = []
    wh, rest, cold = [], [], []
    for _ in range(runs):
        ws: list = []
        wh.append(_time(lambda ws=ws: ws.extend(whole_input_gains(res, i) for i in range(m))))
        shootings.append(sum(w["shootings"] for w in ws))
        rest.append(_time(lambda: orbit_margins(res, simulate_checks=False,
                                                whole_input=False)))
        cold.append(_time(lambda: floquet_analysis(name, allocator)))
    w_med, r_med, c_med = (statistics.median(v) for v in (wh, rest, cold))
    per = w_med / statistics.median(shootings)
    print(f"{name} + {allocator}, {runs} runs, median (min-max):")
    print(f"  whole-input gains, {m} inputs, {statistics.median(shootings):g} moved orbits "
          f"{w_med:7.3f} s ({min(wh):.3f}-{max(wh):.3f})")
    print(f"  the other margins (no simulations)   {r_med:7.3f} s ({min(rest):.3f}-"
          f"{max(rest):.3f})   whole-input / other = {w_med / r_med:.2f}")
    print(f"  one cold floquet_analysis            {c_med:7.3f} s ({min(cold):.3f}-"
          f"{max(cold):.3f})   cold shooting / warm moved orbit = {c_med / per:.1f}")


def _monodromy_loop(lin, mats, stiff: float = 0.0):
    """The monodromy one sub-step at a time (the code the stacked one replaced, issue 23)."""
    import numpy as np

    from tiltalloc.analysis import floquet_orbitlin as FO
    from tiltalloc.analysis.floquet_numerics import expm_taylor, magnus_omega

    h = lin.T / lin.steps
    Phi = np.eye(mats.shape[1])
    for k in range(lin.steps):
        A = mats[3 * k:3 * k + 3]
        if lin.autonomous or (np.array_equal(A[0], A[1]) and np.array_equal(A[1], A[2])):
            Phi = expm_taylor(h * A[1]) @ Phi
            continue
        with np.errstate(all="ignore"):
            ev = np.linalg.eigvals(A[1]) if np.all(np.isfinite(A[1])) else [np.inf]
        rho = max(stiff, float(np.max(np.abs(ev))))
        s = (min(FO.MAX_SUBSTEPS, max(1, math.ceil(h * rho / FO.LAG_H)))
             if math.isfinite(rho) else FO.MAX_SUBSTEPS)
        if s == 1:
            Phi = expm_taylor(magnus_omega(h, *A)) @ Phi
            continue
        sub = np.einsum("pi,ijk->pjk", FO._substep_weights(s), A)
        for j in range(s):
            Phi = expm_taylor(magnus_omega(h / s, *sub[3 * j:3 * j + 3])) @ Phi
    return Phi


def _monodromy(name: str, allocator: str, runs: int, gains: list[float]) -> None:
    import numpy as np

    from tiltalloc.analysis.floquet import floquet_analysis
    from tiltalloc.analysis.floquet_numerics import one_blas_thread
    from tiltalloc.analysis.floquet_orbitlin import linearise

    lin = linearise(floquet_analysis(name, allocator))
    print(f"{name} + {allocator}: one monodromy of the gain-scaled loop, {runs} runs, median")
    print("  input      g   stacked [s]   loop [s]   loop 1 thread [s]   loop/stacked   "
          "loop 1 thread/stacked   |radius diff|")
    for i in (0, lin.m - 1):
        for g in gains:
            G = np.ones(lin.m)
            G[i] = g
            C = lin.closed(G)
            st, lo, l1 = [], [], []
            for _ in range(runs):
                st.append(_time(lambda C=C: lin.monodromy(C)))
                lo.append(_time(lambda C=C: _monodromy_loop(lin, C)))
                with one_blas_thread():
                    l1.append(_time(lambda C=C: _monodromy_loop(lin, C)))
            diff = abs(lin.radius(lin.monodromy(C), lin.T)
                       - lin.radius(_monodromy_loop(lin, C), lin.T))
            s_med, l_med, o_med = (statistics.median(v) for v in (st, lo, l1))
            print(f"  {lin.input_names[i]:8s} {g:6g}   {s_med:10.3f}   {l_med:8.3f}   "
                  f"{o_med:17.3f}   {l_med / s_med:12.2f}   {o_med / s_med:21.2f}   "
                  f"{diff:.2e}")

if __name__ == "__main__":
    main()
