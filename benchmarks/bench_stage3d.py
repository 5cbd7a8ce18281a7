"""The 3-D loop's stage, piece by piece, each timed in a compiled loop of its own.

    python benchmarks/bench_stage3d.py

Where a tilt-rotor ``pinv`` stage's time goes (the pieces :func:`..integrate._stage_body`
inlines): J and A (``model.affine``), the reference (``paths.path_at``), the whole allocation
problem (``loop.build``), the 6 x 8 minimum-norm solve (``minnorm6.min_norm6``), the plant
(``model.derivative``), and the four together.  The state is a tilted, off-hover one (tilts
of a few degrees, speeds a few per cent apart), so no branch takes a hover shortcut.  Only
these pieces compile (about a CPU-minute), not the whole 3-D loop, so a change to one of them
can be timed before the loop is recompiled.  Each figure is the best of a few repeats of the
process's CPU time; on a loaded machine they move by +-20 %, so compare pieces timed in one
run, not across runs.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from tiltalloc.alloc import load_scenario
from tiltalloc.alloc.tilt3d import integrate as IN
from tiltalloc.alloc.tilt3d import loop as LP
from tiltalloc.alloc.tilt3d import minnorm6 as MN
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d import paths as PA
from tiltalloc.alloc.tilt3d.geometry import geometry_from_section


@njit(error_model="numpy")
def _affine(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
            piv6):
    acc = 0.0
    for _ in range(K):
        M.affine(P, s, R, D, FT, B, nu)
        acc += B[0, 0]
    return acc


@njit(error_model="numpy")
def _path(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
          piv6):
    acc = 0.0
    for k in range(K):
        PA.path_at(RP, t + k * 1e-9, ref)
        acc += ref[0, 0]
    return acc


@njit(error_model="numpy")
def _build(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
           piv6):
    acc = 0.0
    for k in range(K):
        LP.build(t + k * 1e-9, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, False,
                 False)
        acc += nu[0]
    return acc


@njit(error_model="numpy")
def _solve(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
           piv6):
    acc = 0.0
    r = V6[0]
    for k in range(K):
        for i in range(6):
            r[i] = nu[i] + k * 1e-12
        MN.min_norm6(B.shape[1], B, r, wu, False, 1e-10, Qt, V6[1], V6[2], V6[3], piv6, u)
        acc += u[0]
    return acc


@njit(error_model="numpy")
def _plant(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
           piv6):
    acc = 0.0
    for _ in range(K):
        M.derivative(s, u, P, R, D, FT, True, kout)
        acc += kout[5]
    return acc


@njit(error_model="numpy")
def _stage(K, t, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, kout, wu, Qt, V6,
           piv6):
    acc = 0.0
    r = V6[0]
    for k in range(K):
        n = LP.build(t + k * 1e-9, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, False,
                     False)
        for i in range(6):
            r[i] = nu[i]
        MN.min_norm6(n, B, r, wu, False, 1e-10, Qt, V6[1], V6[2], V6[3], piv6, u)
        M.derivative(s, u, P, R, D, FT, True, kout)
        acc += kout[5]
    return acc


PIECES = {"J and A (model.affine)": _affine, "reference (paths.path_at)": _path,
          "allocation problem (loop.build)": _build,
          "6 x 8 min-norm solve (minnorm6)": _solve, "plant (model.derivative)": _plant,
          "the four together (a pinv stage)": _stage}


def main(n_calls: int = 300_000, repeats: int = 5) -> None:
    sc = load_scenario("tiltrotor")
    P = LP.pack(sc)
    RP, AT = PA.pack_path(sc.data["reference"]), PA.pack_attitude(sc.data["attitude"])
    s = M.hover_state(geometry_from_section(sc.data["vehicle"]))
    s[M.S_W:M.S_W + 4] *= np.array([1.01, 0.99, 1.02, 0.98])
    s[M.S_W + 4:M.S_W + 8] = [0.05, -0.03, 0.02, 0.01]
    q = np.array([0.999, 0.02, -0.03, 0.01])
    s[M.S_Q:M.S_Q + 4] = q / np.linalg.norm(q)
    W = IN.workspace(len(s), 8)
    ref, R, Rd, D, FT, B, nu, lo, hi, up, u = W[:11]
    args = (0.3, s, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, np.zeros(len(s)),
            np.ones(8), W[18], W[19], W[20])
    _build(1, *args)  # a real B and nu for the solve
    for fn in PIECES.values():
        fn(10, *args)
    print(f"{'piece of a tilt-rotor pinv stage':40s} {'ns per call':>12s}")
    for name, fn in PIECES.items():
        tmin = np.inf
        for _ in range(repeats):
            t0 = time.process_time()
            fn(n_calls, *args)
            tmin = min(tmin, time.process_time() - t0)
        print(f"{name:40s} {tmin / n_calls * 1e9:12.1f}")


if __name__ == "__main__":
    main()
