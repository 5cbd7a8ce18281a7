"""The compiled run of the 3-D loop: fixed-step ode3 (the paper's solver) or adaptive
Dormand-Prince 5(4), the controller evaluated at every stage.

**Why adaptive.**  At exact hover the closed loop's fastest mode, a null-space mode, sits
near -4e4 1/s and relaxes to about -100 1/s within 10 ms; ode3 at dt = 1e-3 (dt lambda ~ -40,
far past its stability limit near -2.5) survives it but mis-integrates it, and since ``pinv``
leaves the null-space coordinates neutral the offset stays for the whole run.  The adaptive
pair takes steps as small as that layer needs and grows them once it has relaxed.  Its steps
land on the output times ``k dt``, so every recorded row is a step's end.  Error norm: RMS of
``err_i / (atol s_i + rtol max(|y_i|, |y_new_i|))``, ``s_i`` the hover w for the squared
speeds and 1 elsewhere, so one atol suits every state.

The kernels allocate nothing: every work array comes from :func:`workspace`.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from ..allocators import general as G
from ..allocators import kernel as AK
from ..simulator.integrator import (
    I_FIRST_LIMIT,
    I_MIN_OMEGA,
    I_NLIMITED,
    I_STOP,
    I_STOP_T,
    count_allocation,
)
from ..status import Status
from . import gait as GS
from . import loop as LP
from . import minnorm6 as MN
from . import model as M

__all__ = ["run", "workspace", "allocator_vector", "C_H", "C_ACCEPTED", "C_REJECTED", "N_CTL"]

_STOPPING, _NONFINITE = int(Status.SINGULAR), int(Status.NONFINITE)
_AT_BOUND = int(Status.AT_BOUND)

# allocator vector
AW_EPS, AW_PREF, AW_RANK_TOL, AW_MAX_ITER, AW_WARM = 0, 1, 2, 3, 4
# adaptive controller state (kept between chunks)
(C_H, C_ACCEPTED, C_REJECTED, C_FSAL, C_RTOL, C_ATOL, C_ADAPTIVE, C_FSAL_ST, C_TINY,
 C_MAX_STEPS) = range(10)
N_CTL = 10

# Dormand-Prince 5(4): nodes, the stage matrix (row i: a_i1 .. a_i,i-1), the 5th-order
# weights (the last stage's row: FSAL) and the error weights b - b*
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_A = np.zeros((7, 6))
_A[1, :1] = [1 / 5]
_A[2, :2] = [3 / 40, 9 / 40]
_A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
_A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
_A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
_A[6, :6] = [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])


def allocator_vector(options: dict, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(AW, W_u, W_v) of the ``[allocator]`` table for n inputs."""
    AW = np.zeros(5)
    AW[AW_EPS] = options["epsilon"]
    AW[AW_PREF] = 1.0 if options["use_preference"] else 0.0
    AW[AW_RANK_TOL] = options["rank_tol"]
    AW[AW_MAX_ITER] = options["max_iter"]
    wu = np.asarray(options["weights"], dtype=float)
    wv = np.asarray(options["output_weights"], dtype=float)
    wv = wv if wv.size == 6 else np.full(6, wv[0])
    # the gait's pinned rows (6 .. n) weigh 1: their scale is set where they are written
    return AW, (wu if wu.size == n else np.full(n, wu[0])), np.concatenate(
        [wv, np.ones(max(0, n - 6))])


def workspace(n_state: int, n_in: int) -> tuple[np.ndarray, ...]:
    """The run's work arrays, in :func:`run`'s order after ``ctl``."""
    # B and nu have room for the gait's k = n - 6 pinned rows (nu: their right side and
    # multipliers too, :func:`.gait.solve`); the 6-row methods read only the first 6
    m = max(6, n_in)
    return (np.zeros((4, 3)), np.zeros((3, 3)), np.eye(3),
            M.work_d(), np.zeros(6),                                   # ref, R, Rd, D, FT
            np.zeros((m, n_in)), np.zeros(6 + 3 * (m - 6)), np.zeros(n_in),  # B nu lo
            np.zeros(n_in),                                            # hi
            np.zeros(n_in), np.zeros(n_in), np.zeros(n_in),           # up, u, u0 (warm start)
            np.zeros(n_in, dtype=np.int64),                            # wset
            *G.workspace(m, n_in),                                     # A, T, ir, vec, perm
            np.zeros((MN.ROWS, n_in)), np.zeros((4, MN.ROWS)),          # Qt, V6 (min_norm6)
            np.zeros(MN.ROWS, dtype=np.int64),                         # piv6
            np.zeros((7, n_state)), np.zeros(n_state), np.zeros(n_state),  # K, y, scale
            np.zeros(n_in), _C, _A, _E)                                # u of the FSAL stage


@inlined
def _stage_body(method, need_pref, t, y, P, RP, AT, AW, wu, wv, info, count, F2, F1, I1, GI,
                kout):
    """Controller then plant at (t, y): the allocated u and kout = f(t, y); the status.

    The work arrays come in three tuples: an inlined function takes at most
    30 arguments (past that CPython passes them as ``*args``, which numba cannot inline)."""
    ref, R, Rd, D, B, GA, GT, GV, Qt, V6 = F2
    FT, nu, lo, hi, up, u, u0 = F1
    wset, GP, piv6 = I1
    fast = method == AK.PINV or method == AK.WPINV or method == AK.NULLSPACE
    n = LP.build(t, y, P, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, need_pref, not fast)
    pref = method == AK.NULLSPACE or AW[AW_PREF] != 0.0
    st = AK.OK
    done = False
    if method == AK.GAIT:  # the null-space coordinates pinned by k more rows (.gait)
        st = GS.solve(t, y, P, B, nu, lo, hi, wu, wv, AW, up, AW[AW_PREF] != 0.0, u0, wset,
                      GA, GT, GI, GV, GP, u)
        done = True
    elif fast:  # the pinv family's full-rank case inline (the stage's hot path)
        r = V6[0]
        for i in range(6):
            acc = nu[i]
            if pref:
                for j in range(n):
                    acc -= B[i, j] * up[j]
            r[i] = acc
        done = MN.min_norm6(n, B, r, wu, method != AK.PINV, AW[AW_RANK_TOL], Qt, V6[1],
                            V6[2], V6[3], piv6, u)
        if done:
            if pref:
                for j in range(n):
                    u[j] += up[j]
        else:  # the general solver reads the bounds (a non-finite problem's u is in them)
            LP.bounds(y, P, n, lo, hi)
    if not done:
        st = G.solve_single(method, 6, n, B, nu, lo, hi, wu, wv, AW[AW_EPS], up,
                            AW[AW_PREF] != 0.0, u0, AW[AW_WARM] != 0.0, wset,
                            AW[AW_RANK_TOL], int(AW[AW_MAX_ITER]), GA, GT, GI, GV, GP, u)
    if method == AK.QP or method == AK.RPI:  # warm start of the next solve
        for j in range(n):
            u0[j] = u[j]
        AW[AW_WARM] = 1.0 if st <= AK.FALLBACK else 0.0
    if count:
        count_allocation(st, t, info)
    M.derivative(y, u, P, R, D, FT, True, kout)
    return st


@hot
def _stage(method, need_pref, t, y, P, RP, AT, AW, wu, wv, info, count,
           ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP, Qt, V6, piv6,
           kout):
    """:func:`_stage_body` as a function of its own (the interval's first stage, the adaptive
    stages and :meth:`.simulate.Run3D.field` call it; ode3's stages inline the body)."""
    return _stage_body(method, need_pref, t, y, P, RP, AT, AW, wu, wv, info, count,
                       (ref, R, Rd, D, B, GA, GT, GV, Qt, V6), (FT, nu, lo, hi, up, u, u0),
                       (wset, GP, piv6), GI, kout)


@inlined
def _interval_start(st, t, k, every, end_row, s, u, P, lo, hi, n, N, info, out, rows, RP, AT,
                    ref, R, Rd):
    """The bookkeeping after an interval's first stage: its row, the limits, the smallest
    speed.  Returns (rows, stop): ``stop`` when the run ends here."""
    if end_row or st >= _STOPPING or k % every == 0:
        LP.record(t, s, u, st, P, RP, AT, ref, R, Rd, out[rows])
        rows += 1
    if end_row:
        return rows, True
    if st >= _STOPPING:
        info[I_STOP] = st
        info[I_STOP_T] = t
        return rows, True
    if st == _AT_BOUND or LP.at_limit(s, u, P, lo, hi, n):
        info[I_NLIMITED] += 1
        if info[I_FIRST_LIMIT] < 0.0:
            info[I_FIRST_LIMIT] = t
    for j in range(N):
        w = LP.signed_root(s[M.S_W + j])
        if w < info[I_MIN_OMEGA]:
            info[I_MIN_OMEGA] = w
    return rows, False


@hot
def run(method, need_pref, P, RP, AT, AW, wu, wv, s, dt, step0, n_steps, every, out, row0,
        info, ctl, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP,
        Qt, V6, piv6, K, y, scale, ufs, c, a, e):
    """Advance ``s`` in place over output steps ``step0 .. step0 + n_steps`` of length dt;
    return the rows written so far (``n_steps = -1``: evaluate and record at step0 only)."""
    ns = s.shape[0]
    n = B.shape[1]
    rows = row0
    N = int(P[M.Q_NROT])
    adaptive = ctl[C_ADAPTIVE] != 0.0
    end_row = n_steps < 0
    F2 = (ref, R, Rd, D, B, GA, GT, GV, Qt, V6)
    F1 = (FT, nu, lo, hi, up, u, u0)
    I1 = (wset, GP, piv6)
    for i in range(1 if end_row else n_steps):
        k = step0 + i
        t = k * dt
        if not adaptive and not end_row:
            # ode3 (Bogacki-Shampine 3): c = (0, 1/2, 3/4), b = (2/9, 1/3, 4/9); its three
            # stages share one inlined body (a real call per stage cost ~1/4 of the stage)
            for stg in range(3):
                cc = 0.0 if stg == 0 else (0.5 if stg == 1 else 0.75)
                if stg == 0:
                    for j in range(ns):
                        y[j] = s[j]
                else:
                    for j in range(ns):
                        y[j] = s[j] + cc * dt * K[stg - 1, j]
                st = _stage_body(method, need_pref, t + cc * dt, y, P, RP, AT, AW, wu, wv,
                                 info, True, F2, F1, I1, GI, K[stg])
                if stg == 0:
                    ctl[C_FSAL] = 0.0
                    rows, halt = _interval_start(st, t, k, every, False, s, u, P, lo, hi, n,
                                                 N, info, out, rows, RP, AT, ref, R, Rd)
                    if halt:
                        return rows
                elif st >= _STOPPING:
                    info[I_STOP] = st
                    info[I_STOP_T] = t + cc * dt
                    return rows
            ok = True
            for j in range(ns):
                y[j] = s[j] + dt * (2.0 / 9.0 * K[0, j] + 1.0 / 3.0 * K[1, j]
                                    + 4.0 / 9.0 * K[2, j])
                if not math.isfinite(y[j]):
                    ok = False
            if ok:
                for j in range(ns):
                    s[j] = y[j]
            else:  # keep the last finite state
                info[I_STOP] = _NONFINITE
                info[I_STOP_T] = t + dt
                return rows
            LP.project(s)
            continue
        # the controller at the interval's start: the row, the limits (adaptive, end row)
        if adaptive and ctl[C_FSAL] != 0.0:
            st = int(ctl[C_FSAL_ST])
            for j in range(n):
                u[j] = ufs[j]
        else:
            st = _stage(method, need_pref, t, s, P, RP, AT, AW, wu, wv, info, not end_row,
                        ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP,
                        Qt, V6, piv6, K[0])
            ctl[C_FSAL] = 1.0 if adaptive else 0.0
            for j in range(n):
                ufs[j] = u[j]
            ctl[C_FSAL_ST] = st
        rows, halt = _interval_start(st, t, k, every, end_row, s, u, P, lo, hi, n, N, info,
                                     out, rows, RP, AT, ref, R, Rd)
        if halt:
            return rows
        # adaptive: Dormand-Prince 5(4) steps from t to t + dt, the last one landing on it
        t_end = (k + 1) * dt
        tc = t
        rtol = ctl[C_RTOL]
        atol = ctl[C_ATOL]
        tries = 0
        while tc < t_end:
            # the budget (sim.max_steps): a loop too stiff to step explicitly stops here
            # instead of crawling on ever smaller steps
            tries += 1
            if tries > ctl[C_MAX_STEPS]:
                ctl[C_TINY] = 2.0
                info[I_STOP] = _NONFINITE
                info[I_STOP_T] = tc
                ctl[C_FSAL] = 0.0
                return rows
            h = ctl[C_H]
            land = tc + h >= t_end - 1e-12 * dt
            if land:
                h = t_end - tc
            stop = 0
            for stg in range(1, 7):
                for j in range(ns):
                    acc = 0.0
                    for q in range(stg):
                        acc += a[stg, q] * K[q, j]
                    y[j] = s[j] + h * acc
                st = _stage(method, need_pref, tc + c[stg] * h, y, P, RP, AT, AW, wu, wv,
                            info, True, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA,
                            GT, GI, GV, GP, Qt, V6, piv6, K[stg])
                if st >= _STOPPING:
                    stop = st
                    break
            err = 0.0
            finite = stop == 0
            if finite:
                for j in range(ns):  # y holds the 5th-order solution (the last stage's point)
                    ej = 0.0
                    for q in range(7):
                        ej += e[q] * K[q, j]
                    sc = atol * scale[j] + rtol * max(abs(s[j]), abs(y[j]))
                    r = h * ej / sc
                    if not math.isfinite(r):
                        finite = False
                    err += r * r
                err = math.sqrt(err / ns)
            if not finite or err > 1.0:
                ctl[C_REJECTED] += 1
                fac = 0.2 if not finite or err != err else max(0.2, 0.9 * err ** -0.2)
                ctl[C_H] = h * fac
                if ctl[C_H] < 1e-14 * max(1.0, abs(tc)):
                    ctl[C_TINY] = 0.0 if stop else 1.0  # the step, not the state, gave out
                    info[I_STOP] = stop if stop else _NONFINITE
                    info[I_STOP_T] = tc
                    ctl[C_FSAL] = 0.0
                    return rows
                continue
            ctl[C_ACCEPTED] += 1
            for j in range(ns):
                s[j] = y[j]
            LP.project(s)
            for j in range(ns):
                K[0, j] = K[6, j]  # FSAL
            for j in range(n):
                ufs[j] = u[j]
            ctl[C_FSAL_ST] = st
            fac = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if not land or h * fac < ctl[C_H]:
                ctl[C_H] = h * fac
            tc = t_end if land else tc + h
        ctl[C_FSAL] = 1.0
    return rows
