"""What a real vehicle adds to the 3-D loop, compiled (all off by default; issue 22 item 3).

The planar realism (:mod:`tiltalloc.alloc.loops.realism`) in 3-D, with the planar keys where
they mean the same:

- **plant/controller split** -- the plant integrates its own geometry (``plant.mass``,
  ``plant.inertia``, ``plant.k_f``: a second parameter vector ``Pp`` packed like the
  controller's ``Pc``) while the controller keeps ``[vehicle]``;
- **motors** -- a first-order lag ``omega_r' = (omega_c - omega_r) / tau`` from the speed the
  loop commands (its integrator of w') to the one the rotor turns at (N states appended to
  the state), capped ``|omega_r'| <= max_rate``; without a lag, ``max_rate`` caps the plant's
  ``|omega'| = |w'| / (2 |omega|)``;
- **faults** -- from ``fault.time`` rotor ``fault.propeller`` loses effectiveness (its K_F and
  K_M scaled by ``fault.effectiveness``: a lost rotor takes away its thrust, and with it the
  effect of its tilt) or sticks (its w and its tilt held); the controller learns of it
  ``fault.detection_delay`` later: its model scales the same way, and a lost (effectiveness
  0) or stuck rotor's inputs, w' and alpha', are pinned at 0 and leave the preference;
- **sampled control and delay** -- the controller runs every ``period`` output steps (sim.dt),
  zero-order held, its output delayed by ``controller.delay`` samples; the integrators step
  from sample instant to sample instant (the adaptive steps land on every k dt) with the
  held u, so the plant never sees a u change inside a step;
- **noise** -- seeded Gaussian noise on the measured position (3), velocity (3), rotor
  speeds and tilts (not on the attitude or the body rate: the planar keys have none), drawn
  per controller sample (or per output step when the controller is continuous) with the
  planar generator (SplitMix64 of seed and draw index, Box-Muller);
- **disturbance** -- a constant force (world frame) and torque (body frame) on the plant.

Faults and noise change at output-step boundaries (k dt), as the planar loops' do at steps.
A run with every feature off takes :func:`tiltalloc.alloc.tilt3d.integrate.run`, unchanged.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from .._jit import hot, inlined
from ..allocators import general as G
from ..allocators import kernel as AK
from ..loops.realism import _splitmix, _uniform  # the planar noise generator, shared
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
from . import integrate as IN
from . import loop as LP
from . import model as M
from .geometry import MAX_ROTORS, Geometry

__all__ = ["is_on", "plant_geometry", "pack", "new_state", "run", "Realism",
           "FAULT_LOSS", "FAULT_STUCK"]

FAULT_LOSS, FAULT_STUCK = 0, 1
_STOPPING, _NONFINITE = int(Status.SINGULAR), int(Status.NONFINITE)
_AT_BOUND = int(Status.AT_BOUND)

# --- the realism vector V ------------------------------------------------------------------
V_SAMPLED, V_PERIOD, V_DELAY, V_MOTOR, V_TAU, V_MAXRATE = 0, 1, 2, 3, 4, 5
V_FAULT_T, V_FAULT_I, V_FAULT_KIND, V_FAULT_EFF, V_DETECT_T = 6, 7, 8, 9, 10
V_NOISE, V_NPOS, V_NVEL, V_NOMEGA, V_NTILT, V_SEED = 11, 12, 13, 14, 15, 16
V_WIND, V_F, V_T = 17, 18, 21
N_V = 24

# --- the realism state X (between steps and chunks) ----------------------------------------
X_FAULT_ON, X_DETECTED, X_STATUS, X_STUCK_W, X_STUCK_A, X_PIN = 0, 1, 2, 3, 4, 5
X_NZ = 8                                  # normals of the current draw: 6 + rotors + tilts
X_UH = X_NZ + 6 + 2 * MAX_ROTORS          # the held output (one per input)
X_RING = X_UH + 2 * MAX_ROTORS            # delay line: n (delay + 1)


def is_on(d: dict[str, Any]) -> bool:
    """Whether any realism key of a 3-D scenario's data is on."""
    pl, mot, fa, c, nz, w = (d["plant"], d["motor"], d["fault"], d["controller"], d["noise"],
                             d["disturbance"])
    return (any(pl[k] is not None for k in ("mass", "inertia", "k_f"))
            or mot["time_constant"] > 0 or math.isfinite(mot["max_rate"])
            or math.isfinite(fa["time"]) or c["rate"] > 0
            or any(nz[k] > 0 for k in ("position", "velocity", "omega", "tilt"))
            or any(w["force"]) or any(w["torque"]))


def plant_geometry(geo: Geometry, plant: dict[str, Any]) -> Geometry:
    """The plant's own geometry: ``[plant]`` mass, inertia and K_F where given."""
    kf = plant["k_f"]
    rotors = geo.rotors
    if kf is not None:
        kf = kf * geo.n_rotors if len(kf) == 1 else kf
        rotors = tuple(replace(r, k_f=float(k)) for r, k in zip(rotors, kf, strict=True))
    return Geometry(geo.mass if plant["mass"] is None else float(plant["mass"]),
                    geo.inertia if plant["inertia"] is None else np.diag(plant["inertia"]),
                    rotors)


def pack(d: dict[str, Any]) -> np.ndarray:
    """The realism vector V of a 3-D scenario's data."""
    V = np.zeros(N_V)
    mot, fa, c, nz, w = d["motor"], d["fault"], d["controller"], d["noise"], d["disturbance"]
    if c["rate"] > 0:
        V[V_SAMPLED], V[V_PERIOD] = 1.0, round(1.0 / (c["rate"] * d["sim"]["dt"]))
    V[V_DELAY] = c["delay"]
    V[V_MOTOR], V[V_TAU], V[V_MAXRATE] = mot["time_constant"] > 0, mot["time_constant"], \
        mot["max_rate"]
    V[V_FAULT_T], V[V_FAULT_I] = fa["time"], fa["propeller"] - 1
    V[V_FAULT_KIND] = FAULT_STUCK if fa["kind"] == "stuck" else FAULT_LOSS
    V[V_FAULT_EFF], V[V_DETECT_T] = fa["effectiveness"], fa["time"] + fa["detection_delay"]
    V[V_NPOS], V[V_NVEL], V[V_NOMEGA], V[V_NTILT] = (nz[k] for k in ("position", "velocity",
                                                                     "omega", "tilt"))
    V[V_NOISE] = any(V[V_NPOS:V_NTILT + 1] > 0)
    V[V_SEED] = nz["seed"]
    V[V_F:V_F + 3], V[V_T:V_T + 3] = w["force"], w["torque"]
    V[V_WIND] = any(w["force"]) or any(w["torque"])
    return V


def new_state(V: np.ndarray, n: int) -> np.ndarray:
    """A fresh realism state for V and n inputs (no fault yet, nothing held)."""
    return np.zeros(X_RING + n * (int(V[V_DELAY]) + 1))


# --- compiled pieces -----------------------------------------------------------------------

@inlined
def _draw_noise(j, V, X, count):
    """``count`` standard normals of draw j into X[X_NZ:]: the planar generator's stream."""
    key = _splitmix(np.uint64(np.int64(V[V_SEED])))
    z = _splitmix(key ^ _splitmix(np.uint64(np.int64(j))))
    for i in range((count + 1) // 2):
        z = _splitmix(z)
        u1 = _uniform(z)
        z = _splitmix(z)
        u2 = _uniform(z)
        r = math.sqrt(-2.0 * math.log(u1))
        X[X_NZ + 2 * i] = r * math.cos(2.0 * math.pi * u2)
        if 2 * i + 1 < count:
            X[X_NZ + 2 * i + 1] = r * math.sin(2.0 * math.pi * u2)


@inlined
def _tilt_slot(P, i):
    """Index into the state of rotor i's tilt (-1: a fixed rotor)."""
    b = M.Q_ROT0 + M.ROT_STRIDE * i
    if P[b + M.R_TILTS] == 0.0:
        return -1
    return M.S_W + int(P[M.Q_NROT]) + int(P[b + M.R_TIDX])


@inlined
def plant_view(y, nb, Pc, V, X, yp):
    """The state the plant acts on: the realised rotor speeds (motor states), a stuck rotor's
    held w and tilt."""
    for j in range(nb):
        yp[j] = y[j]
    N = int(Pc[M.Q_NROT])
    if V[V_MOTOR] != 0.0:
        for i in range(N):
            om = y[nb + i]
            yp[M.S_W + i] = om * abs(om)
    if X[X_FAULT_ON] != 0.0 and V[V_FAULT_KIND] == FAULT_STUCK:
        i = int(V[V_FAULT_I])
        yp[M.S_W + i] = X[X_STUCK_W]
        ts = _tilt_slot(Pc, i)
        if ts >= 0:
            yp[ts] = X[X_STUCK_A]


@inlined
def measure(yp, nb, Pc, V, X, ym):
    """What the controller measures: the plant's view plus the noise of the current draw."""
    for j in range(nb):
        ym[j] = yp[j]
    if V[V_NOISE] == 0.0:
        return
    for j in range(3):
        ym[M.S_P + j] += V[V_NPOS] * X[X_NZ + j]
        ym[M.S_V + j] += V[V_NVEL] * X[X_NZ + 3 + j]
    N = int(Pc[M.Q_NROT])
    for i in range(nb - M.S_W):
        z = X[X_NZ + 6 + i]
        if i < N:  # noise on omega, not on omega^2
            om = LP.signed_root(ym[M.S_W + i]) + V[V_NOMEGA] * z
            ym[M.S_W + i] = om * abs(om)
        else:
            ym[M.S_W + i] += V[V_NTILT] * z


@inlined
def _events(k, t, y, yp, nb, Pc, Pp, V, X):
    """Fault on, fault detected, noise drawn: at the start of output step k (time t)."""
    i = int(V[V_FAULT_I])
    b = M.Q_ROT0 + M.ROT_STRIDE * i
    if X[X_FAULT_ON] == 0.0 and t >= V[V_FAULT_T]:
        plant_view(y, nb, Pc, V, X, yp)  # before the flag: the w and tilt it sticks at
        X[X_STUCK_W] = yp[M.S_W + i]
        ts = _tilt_slot(Pc, i)
        X[X_STUCK_A] = yp[ts] if ts >= 0 else 0.0
        X[X_FAULT_ON] = 1.0
        if V[V_FAULT_KIND] == FAULT_LOSS:
            Pp[b + M.R_KF] *= V[V_FAULT_EFF]
            Pp[b + M.R_KM] *= V[V_FAULT_EFF]
    if X[X_DETECTED] == 0.0 and t >= V[V_DETECT_T]:
        X[X_DETECTED] = 1.0
        if V[V_FAULT_KIND] == FAULT_LOSS:
            Pc[b + M.R_KF] *= V[V_FAULT_EFF]
            Pc[b + M.R_KM] *= V[V_FAULT_EFF]
            X[X_PIN] = 1.0 if V[V_FAULT_EFF] == 0.0 else 0.0
        else:
            X[X_PIN] = 1.0
    period = int(V[V_PERIOD]) if V[V_SAMPLED] != 0.0 else 1
    sample = k % period == 0
    if sample and V[V_NOISE] != 0.0:
        _draw_noise(k // period, V, X, nb - M.S_W + 6)
    return sample


@inlined
def _pin(Pc, V, X, s, B, lo, hi, up, need_pref):
    """A detected lost or stuck rotor: its w' and alpha' have no effect and are held at 0,
    and the preference's mean leaves it out."""
    if X[X_PIN] == 0.0:
        return
    i = int(V[V_FAULT_I])
    N = int(Pc[M.Q_NROT])
    ts = _tilt_slot(Pc, i)
    for c in (i, ts - M.S_W):
        if c < 0:
            continue
        for r in range(6):
            B[r, c] = 0.0
        lo[c] = 0.0
        hi[c] = 0.0
        up[c] = 0.0
    if need_pref and N > 1:
        mean = 0.0
        for j in range(N):
            if j != i:
                mean += s[M.S_W + j]
        mean /= N - 1
        h = Pc[M.Q_HOLD]
        for j in range(N):
            if j != i:
                up[j] = -h * (s[M.S_W + j] - mean)


@hot
def control(method, need_pref, t, ym, Pc, V, X, RP, AT, AW, wu, wv, info, count,
            ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP):
    """The controller at (t, measured state ym): the allocated u; the status (as
    :func:`tiltalloc.alloc.tilt3d.integrate._stage`, with a detected fault pinned)."""
    n = LP.build(t, ym, Pc, RP, AT, ref, R, Rd, D, FT, B, nu, lo, hi, up, need_pref)
    _pin(Pc, V, X, ym, B, lo, hi, up, need_pref)
    pref = method == AK.NULLSPACE or AW[IN.AW_PREF] != 0.0
    if method == AK.GAIT:  # the null-space coordinates pinned by k more rows (.gait)
        st = GS.solve(t, ym, Pc, B, nu, lo, hi, wu, wv, AW, up, AW[IN.AW_PREF] != 0.0, u0,
                      wset, GA, GT, GI, GV, GP, u)
    elif (method == AK.PINV or method == AK.WPINV or method == AK.NULLSPACE) and \
            G.min_norm_full_rank(method, 6, n, B, nu, wu, up, pref, AW[IN.AW_RANK_TOL], GT,
                                 GV, GP, u):
        st = AK.OK
    else:
        st = G.solve_single(method, 6, n, B, nu, lo, hi, wu, wv, AW[IN.AW_EPS], up,
                            AW[IN.AW_PREF] != 0.0, u0, AW[IN.AW_WARM] != 0.0, wset,
                            AW[IN.AW_RANK_TOL], int(AW[IN.AW_MAX_ITER]), GA, GT, GI, GV, GP,
                            u)
    if method == AK.QP or method == AK.RPI:
        for j in range(n):
            u0[j] = u[j]
        AW[IN.AW_WARM] = 1.0 if st <= AK.FALLBACK else 0.0
    if count:
        count_allocation(st, t, info)
    return st


@inlined
def plant(y, yp, u, nb, Pp, V, X, R, D, FT, ds):
    """ds of the plant (its own geometry) at the plant view yp under u, with the
    disturbance and the motor states."""
    M.derivative(yp, u, Pp, R, D, FT, False, ds)
    if V[V_WIND] != 0.0:
        im = 1.0 / Pp[M.Q_MASS]
        for j in range(3):
            ds[M.S_V + j] += im * V[V_F + j]
        a, b, c = M._imul(Pp, M.Q_IINV, V[V_T], V[V_T + 1], V[V_T + 2])
        ds[M.S_WB] += a
        ds[M.S_WB + 1] += b
        ds[M.S_WB + 2] += c
    N = int(Pp[M.Q_NROT])
    cap = V[V_MAXRATE]
    if V[V_MOTOR] != 0.0:
        for i in range(N):
            d = (LP.signed_root(y[M.S_W + i]) - y[nb + i]) / V[V_TAU]
            if cap < np.inf and math.isfinite(d):  # never turn a NaN into a finite rate
                d = min(max(d, -cap), cap)
            ds[nb + i] = d
    elif cap < np.inf:
        for i in range(N):  # |omega'| = |w'| / (2 |omega|) <= cap
            lim = 2.0 * math.sqrt(abs(y[M.S_W + i])) * cap
            d = ds[M.S_W + i]
            if math.isfinite(d):
                ds[M.S_W + i] = min(max(d, -lim), lim)


@hot
def stage(method, need_pref, sampled, t, y, nb, Pc, Pp, V, X, RP, AT, AW, wu, wv, info,
          count, yp, ym, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV,
          GP, kout):
    """kout = f(t, y): the controller (unless it is sampled: then u holds its output), then
    the plant; the status."""
    plant_view(y, nb, Pc, V, X, yp)
    st = int(X[X_STATUS])
    if not sampled:
        measure(yp, nb, Pc, V, X, ym)
        st = control(method, need_pref, t, ym, Pc, V, X, RP, AT, AW, wu, wv, info, count,
                     ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP)
    plant(y, yp, u, nb, Pp, V, X, R, D, FT, kout)
    return st


@inlined
def _deliver(j, V, X, u, n):
    """Sample j's output is in u; replace it by the one the delay line releases now (the
    first output until ``delay`` samples have passed)."""
    d = int(V[V_DELAY])
    if d == 0:
        return
    m = d + 1
    if j == 0:
        for slot in range(m):
            for c in range(n):
                X[X_RING + n * slot + c] = u[c]
    w = j % m
    for c in range(n):
        X[X_RING + n * w + c] = u[c]
    r = (j - d) % m if j >= d else 0
    for c in range(n):
        u[c] = X[X_RING + n * r + c]


@hot
def run(method, need_pref, Pc, Pp, V, X, RP, AT, AW, wu, wv, s, nb, dt, step0, n_steps,
        every, out, row0, info, ctl, yp, ym, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0,
        wset, GA, GT, GI, GV, GP, Qt, V6, piv6, K, y, scale, ufs, c, a, e):
    """:func:`tiltalloc.alloc.tilt3d.integrate.run` with the realism on: advance ``s``
    (base state, then the motor states) in place over output steps ``step0 .. step0 +
    n_steps``; return the rows written so far (``n_steps = -1``: record step0 only)."""
    ns = s.shape[0]
    n = B.shape[1]
    rows = row0
    N = int(Pc[M.Q_NROT])
    adaptive = ctl[IN.C_ADAPTIVE] != 0.0
    sampled = V[V_SAMPLED] != 0.0
    period = int(V[V_PERIOD]) if sampled else 1
    end_row = n_steps < 0
    count = not end_row  # numba: no control flow inside a call's arguments
    count_stage = count and not sampled
    count_inner = not sampled
    for i in range(1 if end_row else n_steps):
        k = step0 + i
        t = k * dt
        sample = _events(k, t, s, yp, nb, Pc, Pp, V, X)
        if sampled and sample:  # the controller's sample, held until the next
            plant_view(s, nb, Pc, V, X, yp)
            measure(yp, nb, Pc, V, X, ym)
            st = control(method, need_pref, t, ym, Pc, V, X, RP, AT, AW, wu, wv, info,
                         count, ref, R, Rd, D, FT, B, nu, lo, hi, up, u, u0, wset, GA,
                         GT, GI, GV, GP)
            _deliver(k // period, V, X, u, n)
            X[X_STATUS] = st
            for j in range(n):
                X[X_UH + j] = u[j]
        if sampled:
            for j in range(n):
                u[j] = X[X_UH + j]
        # no FSAL across output steps: faults, noise and samples change there
        st = stage(method, need_pref, sampled, t, s, nb, Pc, Pp, V, X, RP, AT, AW, wu, wv,
                   info, count_stage, yp, ym, ref, R, Rd, D, FT, B, nu, lo,
                   hi, up, u, u0, wset, GA, GT, GI, GV, GP, K[0])
        for j in range(n):
            ufs[j] = u[j]
        if end_row or st >= _STOPPING or k % every == 0:
            LP.record(t, yp, ufs, st, Pc, RP, AT, ref, R, Rd, out[rows])
            rows += 1
        if end_row:
            return rows
        if st >= _STOPPING:
            info[I_STOP] = st
            info[I_STOP_T] = t
            return rows
        if st == _AT_BOUND or LP.at_limit(yp, ufs, Pc, lo, hi, n):
            info[I_NLIMITED] += 1
            if info[I_FIRST_LIMIT] < 0.0:
                info[I_FIRST_LIMIT] = t
        for j in range(N):
            w = LP.signed_root(yp[M.S_W + j])
            if w < info[I_MIN_OMEGA]:
                info[I_MIN_OMEGA] = w
        if not adaptive:
            for stg in range(1, 3):  # ode3 (Bogacki-Shampine 3)
                cc = 0.5 if stg == 1 else 0.75
                for j in range(ns):
                    y[j] = s[j] + cc * dt * K[stg - 1, j]
                st = stage(method, need_pref, sampled, t + cc * dt, y, nb, Pc, Pp, V, X, RP,
                           AT, AW, wu, wv, info, count_inner, yp, ym, ref, R, Rd, D, FT, B,
                           nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP, K[stg])
                if st >= _STOPPING:
                    info[I_STOP] = st
                    info[I_STOP_T] = t + cc * dt
                    return rows
            ok = True
            for j in range(ns):
                y[j] = s[j] + dt * (2.0 / 9.0 * K[0, j] + 1.0 / 3.0 * K[1, j]
                                    + 4.0 / 9.0 * K[2, j])
                if not math.isfinite(y[j]):
                    ok = False
            if not ok:
                info[I_STOP] = _NONFINITE
                info[I_STOP_T] = t + dt
                return rows
            for j in range(ns):
                s[j] = y[j]
            LP.project(s)
            continue
        t_end = (k + 1) * dt  # adaptive Dormand-Prince 5(4), landing on t_end
        tc = t
        rtol = ctl[IN.C_RTOL]
        atol = ctl[IN.C_ATOL]
        tries = 0
        while tc < t_end:
            tries += 1  # the budget (sim.max_steps), as in integrate.run
            if tries > ctl[IN.C_MAX_STEPS]:
                ctl[IN.C_TINY] = 2.0
                info[I_STOP] = _NONFINITE
                info[I_STOP_T] = tc
                return rows
            h = ctl[IN.C_H]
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
                st = stage(method, need_pref, sampled, tc + c[stg] * h, y, nb, Pc, Pp, V, X,
                           RP, AT, AW, wu, wv, info, count_inner, yp, ym, ref, R, Rd, D, FT,
                           B, nu, lo, hi, up, u, u0, wset, GA, GT, GI, GV, GP, K[stg])
                if st >= _STOPPING:
                    stop = st
                    break
            err = 0.0
            finite = stop == 0
            if finite:
                for j in range(ns):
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
                ctl[IN.C_REJECTED] += 1
                fac = 0.2 if not finite or err != err else max(0.2, 0.9 * err ** -0.2)
                ctl[IN.C_H] = h * fac
                if ctl[IN.C_H] < 1e-14 * max(1.0, abs(tc)):
                    ctl[IN.C_TINY] = 0.0 if stop else 1.0
                    info[I_STOP] = stop if stop else _NONFINITE
                    info[I_STOP_T] = tc
                    return rows
                continue
            ctl[IN.C_ACCEPTED] += 1
            for j in range(ns):
                s[j] = y[j]
            LP.project(s)
            for j in range(ns):
                K[0, j] = K[6, j]  # FSAL within the output step
            fac = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if not land or h * fac < ctl[IN.C_H]:
                ctl[IN.C_H] = h * fac
            tc = t_end if land else tc + h
    return rows


class Realism:
    """What :class:`tiltalloc.alloc.tilt3d.simulate.Run3D` adds for a run with realism on:
    the plant's parameter vector, V, X, the start state with the motor states, the work."""

    def __init__(self, r3, d: dict[str, Any]):
        geo = r3.geometry
        self.Pc = r3.P.copy()  # a detected fault edits the controller's copy
        self.Pp = M.pack(plant_geometry(geo, d["plant"]), d["controller"], d["limits"])
        self.V = pack(d)
        self.X = new_state(self.V, r3.n)
        self.nb = len(r3.s0)
        n_mot = geo.n_rotors if self.V[V_MOTOR] else 0
        self.s0 = np.r_[r3.s0, np.sqrt(np.abs(r3.s0[M.S_W:M.S_W + n_mot]))]
        self.view = (np.zeros(self.nb), np.zeros(self.nb))
        self.work = IN.workspace(len(self.s0), r3.n)
        scale = self.work[-5]
        scale[:] = 1.0
        scale[M.S_W:M.S_W + geo.n_rotors] = max(r3.P[M.Q_WHOVER], 1.0)
        scale[self.nb:] = math.sqrt(scale[M.S_W])

    def advance(self, r3, s, dt, step0, n_steps, every, out, row0, info) -> int:
        return run(r3.method, r3.need_pref, self.Pc, self.Pp, self.V, self.X, r3.RP, r3.AT,
                   r3.AW, r3.wu, r3.wv, s, self.nb, dt, step0, n_steps, every, out, row0,
                   info, r3.ctl, *self.view, *self.work)
