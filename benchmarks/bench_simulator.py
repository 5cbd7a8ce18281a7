"""Speed of the compiled ode3 loop, as ratios measured side by side in one run.

    python benchmarks/bench_simulator.py

1. FL3 + pinv, compiled, against a plain numpy loop of the same computation (same reference,
   effectiveness, pseudo-inverse, plant and ode3 stages; checked to give the same state).
2. FL3 + qp (native active set, warm-started) against FL3 + pinv, with omega_min = 20 so
   that bounds become active.
3. Long runs: 2000 s and 100 000 s of simulated time.
4. Generality against a hand-specialised kernel: FL3 + pinv on the circle written as one
   scalar numba function (no allocator seam, no recorder, no parameter vectors), side by
   side with the general path (loop dispatch, Fourier reference, allocator dispatch,
   bookkeeping), decimated and with every step recorded; and the ellipse against the circle.
5. ``fl3-real`` (every realism feature on: 100 Hz control with a sample of delay, motor lag and
   rate cap, mass error, noise, wind) with FL3 + qp, against the same loop with everything
   off.  The target is >= 0.8 M steps/s.
6. The tilt-rotor loop (fl3d) + pinv against planar FL3 + pinv, and the adaptive run's
   cost per simulated second (``--tilt3d`` runs this part alone; see :func:`tilt3d`).
7. Everything off against the main this branch started from, side by side: set
   ``TILTALLOC_BASELINE`` to a checkout of that commit (e.g.
   ``git archive d3b2997 | tar -x -C /tmp/base``).  Both trees run the same workloads in
   child processes, one workload per process, alternating A, B, A, B, ... so that the
   machine's load hits both alike; each figure is the best over its processes.  Many
   processes, not many runs in one: on the reference VM a whole process runs either fast or
   ~1.6x slower (seen in both trees, on either core, with ASLR off), so a best of a few
   processes compared that luck, not the trees.  The target is a ratio within 5 %.
Each figure is the best of a few repeats of the process's CPU time (``time.process_time``:
the kernels are single-threaded, so on an idle machine it equals the wall time, and on a
shared one it leaves out the time other processes held the core).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
from numba import njit

from tiltalloc.alloc import load_scenario, simulate


def numpy_fl3(sc, n_steps: int) -> np.ndarray:
    """FL3 + pinv written as a user would with numpy, stage by stage."""
    veh, ref = sc.vehicle, sc.reference
    k1, k2, k3 = sc.get("controller.gains")
    m, kf, th, r = veh.mass, veh.k_f, veh.theta, veh.r
    J = np.diag([math.cos(th), math.sin(th)]) @ np.array([[kf, kf], [kf, -kf]])
    h = sc.get("sim.dt")

    def rot(p):
        return np.array([[math.cos(p), -math.sin(p)], [math.sin(p), math.cos(p)]])

    def f(t, s):
        p, v, w, al = s[0:2], s[2:4], s[4:6], s[6]
        phi = (1 - r) * al
        R = rot(phi)
        dR = rot(phi + math.pi / 2)
        q = w**2
        a = R @ J @ q / m
        B = np.hstack([R @ J @ np.diag(2 * w) / m, ((1 - r) * dR @ J @ q / m)[:, None]])
        d = ref.evaluate(t)
        nu = d[3] + k1 * (d[2] - a) + k2 * (d[1] - v) + k3 * (d[0] - p)
        u = B.T @ np.linalg.solve(B @ B.T, nu)
        return np.concatenate([v, a, u])

    s = sc.initial_state()
    for k in range(n_steps):
        t = k * h
        f1 = f(t, s)
        f2 = f(t + h / 2, s + h / 2 * f1)
        f3 = f(t + 3 * h / 4, s + 3 * h / 4 * f2)
        s = s + h * (2 / 9 * f1 + 1 / 3 * f2 + 4 / 9 * f3)
    return s


@njit(cache=True, error_model="numpy")
def specialised_fl3_pinv(n_steps, h, m, kf, th, r, R, V, k1, k2, k3, x, y, vx, vy, w1, w2, al):
    """FL3 + pinv on the paper's circle, by hand: the same ode3 and controller at every
    stage, everything a scalar.  Returns the final state."""
    W = V / R
    ct, st, one_r = math.cos(th), math.sin(th), 1.0 - r
    kc = kf / m
    s = np.array([x, y, vx, vy, w1, w2, al])
    k = np.zeros((3, 7))
    y_ = np.zeros(7)
    for i in range(n_steps):
        t0 = i * h
        for stage in range(3):
            if stage == 0:
                t, c = t0, 0.0
            elif stage == 1:
                t, c = t0 + 0.5 * h, 0.5 * h
            else:
                t, c = t0 + 0.75 * h, 0.75 * h
            for j in range(7):
                y_[j] = s[j] + (c * k[stage - 1, j] if stage > 0 else 0.0)
            cw, sw = math.cos(W * t), math.sin(W * t)
            phi = one_r * y_[6]
            cp, sp = math.cos(phi), math.sin(phi)
            c1x, c1y = kc * (cp * ct - sp * st), kc * (sp * ct + cp * st)
            c2x, c2y = kc * (cp * ct + sp * st), kc * (sp * ct - cp * st)
            q1, q2 = y_[4] * y_[4], y_[5] * y_[5]
            ax, ay = c1x * q1 + c2x * q2, c1y * q1 + c2y * q2
            b00, b10 = 2 * y_[4] * c1x, 2 * y_[4] * c1y
            b01, b11 = 2 * y_[5] * c2x, 2 * y_[5] * c2y
            b02, b12 = -one_r * ay, one_r * ax
            n0 = (-R * W**3 * sw + k1 * (R * W * W * cw - ax) + k2 * (R * W * sw - y_[2])
                  + k3 * (R - R * cw - y_[0]))
            n1 = (R * W**3 * cw + k1 * (R * W * W * sw - ay) + k2 * (-R * W * cw - y_[3])
                  + k3 * (-R * sw - y_[1]))
            g00 = b00 * b00 + b01 * b01 + b02 * b02
            g01 = b00 * b10 + b01 * b11 + b02 * b12
            g11 = b10 * b10 + b11 * b11 + b12 * b12
            det = g00 * g11 - g01 * g01
            z0 = (g11 * n0 - g01 * n1) / det
            z1 = (g00 * n1 - g01 * n0) / det
            d = k[stage]
            d[0], d[1], d[2], d[3] = y_[2], y_[3], ax, ay
            d[4] = b00 * z0 + b10 * z1
            d[5] = b01 * z0 + b11 * z1
            d[6] = b02 * z0 + b12 * z1
        for j in range(7):
            s[j] += h * (2.0 / 9.0 * k[0, j] + 1.0 / 3.0 * k[1, j] + 4.0 / 9.0 * k[2, j])
    return s


def best(fn, repeats: int = 3) -> tuple[float, object]:
    out, tmin = None, math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        tmin = min(tmin, time.process_time() - t0)
    return tmin, out


def main() -> None:
    sc = load_scenario("fl3")
    simulate("fl3", "pinv", duration=1.0)  # load the cached kernels
    simulate("fl3", "qp", duration=1.0)

    n_np = 2000
    t_np, s_np = best(lambda: numpy_fl3(sc, n_np), repeats=2)
    res_short = simulate("fl3", "pinv", duration=n_np * 0.01, every=n_np)
    s_c = np.array([res_short[c][-1] for c in sc.loop.state_names])
    dev = np.max(np.abs(s_np - s_c) / (1 + np.abs(s_c)))

    def run(alloc, dur, **kw):
        return lambda: simulate("fl3", alloc, duration=dur, **kw)

    t_pinv, r_pinv = best(run("pinv", 2000.0))
    t_pinv_rec, _ = best(run("pinv", 2000.0, every=1000))
    lim = {"limits.omega_min": 20.0}
    t_qp, r_qp = best(run("qp", 6000.0, overrides=lim, every=1000))
    t_pinv6, _ = best(run("pinv", 6000.0, overrides=lim, every=1000))
    t_long, r_long = best(run("pinv", 100_000.0), repeats=1)

    sps_np = n_np / t_np
    sps_pinv = r_pinv.n_steps / t_pinv
    print(f"{'what':52s} {'steps/s':>12s} {'ratio':>9s}")
    print(f"{'numpy loop, FL3 + pinv (' + str(n_np) + ' steps)':52s} {sps_np:12.4g} {1.0:9.1f}")
    print(f"{'compiled FL3 + pinv, 2000 s, every step recorded':52s} {sps_pinv:12.4g} "
          f"{sps_pinv / sps_np:9.1f}")
    print(f"{'compiled FL3 + pinv, 2000 s, every 1000th recorded':52s} "
          f"{r_pinv.n_steps / t_pinv_rec:12.4g} {r_pinv.n_steps / t_pinv_rec / sps_np:9.1f}")
    sps_qp, sps_p6 = r_qp.n_steps / t_qp, r_qp.n_steps / t_pinv6
    print(f"{'compiled FL3 + qp, 6000 s, omega_min = 20':52s} {sps_qp:12.4g} "
          f"{sps_qp / sps_np:9.1f}")
    print(f"{'compiled FL3 + pinv, same 6000 s run':52s} {sps_p6:12.4g} {sps_p6 / sps_np:9.1f}")
    print(f"qp / pinv speed: {sps_qp / sps_p6:.2f}   (qp at a bound in "
          f"{r_qp.counters['at_bound']} of {r_qp.counters['allocations']} calls)")
    print(f"numpy vs compiled state after {n_np} steps: max relative deviation {dev:.2e}")
    print(f"wall time: 2000 s simulated in {t_pinv:.3f} s; 100 000 s in {t_long:.2f} s "
          f"({r_long.n_steps / t_long:.4g} steps/s, {len(r_long.data)} rows kept)")

    # 4. generality against the hand-specialised kernel, and the ellipse against the circle
    veh = sc.vehicle
    k1, k2, k3 = sc.get("controller.gains")
    args = (0.01, veh.mass, veh.k_f, veh.theta, veh.r, 10.0, 10.0, k1, k2, k3,
            0.0, 0.0, 0.0, 0.0, 200.0, 200.0, 0.0)
    n_sp = 200_000
    specialised_fl3_pinv(10, *args)  # compile / load
    t_sp, s_sp = best(lambda: specialised_fl3_pinv(n_sp, *args), repeats=5)
    t_gen_dec, r_dec = best(run("pinv", 2000.0, every=1000), repeats=5)
    t_gen_rec, _ = best(run("pinv", 2000.0, every=1), repeats=5)
    s_gen = np.array([r_dec[c][-1] for c in sc.loop.state_names])
    dev_sp = np.max(np.abs(s_sp - s_gen) / (1 + np.abs(s_gen)))
    simulate("ellipse", "pinv", duration=1.0)
    t_ell, _ = best(lambda: simulate("ellipse", "pinv", duration=2000.0, every=1000), repeats=5)
    sps_sp = n_sp / t_sp
    print()
    print(f"{'hand-specialised FL3 + pinv kernel (no recorder)':52s} {sps_sp:12.4g} {1.0:9.2f}")
    print(f"{'general path, every 1000th step recorded':52s} {n_sp / t_gen_dec:12.4g} "
          f"{t_sp / t_gen_dec:9.2f}   (target >= 0.6)")
    print(f"{'general path, every step recorded':52s} {n_sp / t_gen_rec:12.4g} "
          f"{t_sp / t_gen_rec:9.2f}   (target >= 0.4)")
    print(f"{'general path on the ellipse, every 1000th recorded':52s} {n_sp / t_ell:12.4g} "
          f"{t_sp / t_ell:9.2f}   (ellipse / circle cost {t_ell / t_gen_dec:.3f})")
    print(f"specialised vs general state after 2000 s: max relative deviation {dev_sp:.2e}")


_CHILD = r"""
import json, sys, time
from tiltalloc.alloc import simulate
out = {}
for name, sc, al, sets in json.loads(sys.argv[1]):
    simulate(sc, al, duration=1.0, overrides=sets)  # load the cached kernels
    t0 = time.process_time()
    for _ in range(3):
        r = simulate(sc, al, duration=2000.0, every=1000, overrides=sets)
    out[name] = 3 * r.n_steps / (time.process_time() - t0)  # CPU time, as best() measures
print(json.dumps(out))
"""

WORKLOADS = [("fl3 + pinv", "fl3", "pinv", []),
             ("fl3 + qp, omega_min = 20", "fl3", "qp", ["limits.omega_min=20"]),
             ("fl4 + pinv", "fl4", "pinv", [])]


def _child(tree: str | None, workloads: list) -> dict[str, float]:
    """The workloads in a child process: of the checkout ``tree`` (an older tree, whose
    package resolves from its own root), or of the installed tiltalloc (``None``; run
    outside the source tree, so that its ``tiltalloc/`` folder cannot shadow the install)."""
    env = dict(os.environ)
    if tree is None:
        env.pop("PYTHONPATH", None)
        env["PYTHONSAFEPATH"] = "1"
    else:
        env["PYTHONPATH"] = tree
    res = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(workloads)], env=env,
                         capture_output=True, text=True, cwd=tree or os.path.expanduser("~"),
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def against_baseline(repeats: int = 12) -> None:
    base = os.environ.get("TILTALLOC_BASELINE")
    if not base:
        print("everything off vs the previous main: set TILTALLOC_BASELINE to its checkout")
        return
    best: dict[str, dict[str, float]] = {"new": {}, "base": {}}
    for _ in range(repeats):
        for w in WORKLOADS:
            for who, tree in (("new", None), ("base", base)):
                for k, v in _child(tree, [w]).items():
                    best[who][k] = max(best[who].get(k, 0.0), v)
    print(f"{'everything off, side by side (best of ' + str(repeats) + ' processes)':52s} "
          f"{'this tree':>12s} {'baseline':>12s} {'ratio':>7s}")
    for name, *_ in WORKLOADS:
        a, b = best["new"][name], best["base"][name]
        print(f"  {name:50s} {a:12.4g} {b:12.4g} {a / b:7.3f}")


def realism() -> None:
    simulate("fl3-real", "qp", duration=1.0)
    t_on, r_on = best(lambda: simulate("fl3-real", "qp", duration=2000.0, every=1000))
    t_off, r_off = best(lambda: simulate("fl3", "qp", duration=2000.0, every=1000))
    on, off = r_on.n_steps / t_on, r_off.n_steps / t_off
    print(f"{'fl3-real + qp, everything on, 2000 s':52s} {on:12.4g} (target >= 0.8e6)")
    print(f"{'fl3 + qp, everything off, same run length':52s} {off:12.4g}")
    print(f"realism on / off: {on / off:.2f}")


def tilt3d(repeats: int = 5) -> None:
    """The tilt-rotor loop (fl3d) + pinv with fixed-step ode3 at dt = 5e-5 s (inside the
    stability limit of its fastest mode at hover, ~ -4e4 1/s: dt lambda ~ -2), side by side
    with planar FL3 + pinv, alternating the two so the machine's load hits both alike.
    Target: >= 0.15x the planar loop's steps/s.  Then the adaptive run's cost per simulated
    second (the 3-D scenarios' default).

    Flop count per stage of the 3-D loop (tilt-rotor: 4 rotors, 4 tilts, J 6 x 8), counted by
    hand from the kernels: R from the quaternion ~35 (1 sqrt); rotor directions ~230 (the
    tilts' cos and sin by angle addition from the last ones computed, so no transcendental
    on almost every stage); wrench ~100; J's 8 columns ~360; A with the gyroscopic term
    ~110; references, e_R and the virtual command ~150 (cos and sin of Omega t); the 6 x 8
    minimum-norm solve by pivoted Householder QR ~900 (6 sqrt, 12 divisions: copy and norms
    ~100, reflectors with the fused norm update ~570, R^T z and the 6 reflectors back ~190);
    plant and the ode3 combination ~120: ~2000 flops a stage, ~6000 a step.  Planar FL3's
    stage is ~150 flops and 4 transcendental and costs ~0.1 us, mostly fixed costs (calls,
    trigonometry, bookkeeping) the 3-D stage also pays.  The 3-D stage's ~2000 flops run at
    ~3 flops/ns (a ~0.7 us stage, the pieces timed in compiled loops): they are latency-bound,
    above all the QR's six reflectors, each waiting on the last (sqrt, divide, dot products,
    update, the next pivot's norm), ~300 ns.  So the ratio is bounded near
    0.1 / (0.1 + 2000 flops / 3 flops/ns) ~ 0.13-0.15 until the flop count or the QR's
    chain of dependent steps shrinks.
    """
    ode3 = {"sim.method": "ode3", "sim.dt": 5e-5}
    simulate("fl3", "pinv", duration=1.0)
    simulate("tiltrotor", "pinv", duration=0.01, overrides=ode3)
    planar, three = math.inf, math.inf
    n_planar = n_three = 0
    for _ in range(repeats):
        t, r = best(lambda: simulate("fl3", "pinv", duration=2000.0, every=1000), repeats=1)
        planar, n_planar = min(planar, t), r.n_steps
        t, r = best(lambda: simulate("tiltrotor", "pinv", duration=10.0, every=1000,
                                     overrides=ode3), repeats=1)
        three, n_three = min(three, t), r.n_steps
    sp, s3 = n_planar / planar, n_three / three
    print(f"{'planar FL3 + pinv, ode3 dt = 0.01, 2000 s':52s} {sp:12.4g} {1.0:9.2f}")
    print(f"{'tilt-rotor fl3d + pinv, ode3 dt = 5e-5, 10 s':52s} {s3:12.4g} {s3 / sp:9.3f}"
          "   (target >= 0.15)")
    for name in ("tiltrotor", "tiltrotor-wobble"):
        t, r = best(lambda n=name: simulate(n, "pinv", duration=100.0), repeats=3)
        c = r.counters
        print(f"adaptive {name} + pinv (rtol = atol = 1e-9): {t / 100.0 * 1e3:.3g} ms CPU per "
              f"simulated second ({c['accepted_steps']} steps, {c['rejected_steps']} "
              f"rejected, {c['allocations']} allocations over 100 s)")


if __name__ == "__main__":
    if "--tilt3d" in sys.argv:
        tilt3d()
        sys.exit(0)
    main()
    realism()
    tilt3d()
    against_baseline()
