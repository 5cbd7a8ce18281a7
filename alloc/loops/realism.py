"""Compiled pieces of the realism features, shared by every loop (all off by default).

What a real vehicle adds to the paper's loop, each a scenario key (``tiltalloc scenarios``):

- **plant/controller split** -- the plant integrates its own model (``[plant]`` mass, k_f per
  propeller, inertias, theta: ``P_PMASS`` ...) while the controller keeps ``[vehicle]``;
- **motors** -- a first-order lag ``omega' = (omega_cmd - omega) / tau`` from the speed the
  loop commands to the one the propeller turns at, and a cap ``|omega'| <= max_rate``;
- **faults** -- from ``fault.time`` one propeller loses effectiveness or sticks; the controller
  learns of it ``fault.detection_delay`` later, and from then its model and the allocation
  bounds reflect it (a lost or stuck propeller is pinned);
- **sampled control and delay** -- the controller runs every ``P_PERIOD`` integration steps,
  zero-order held, its output delayed by ``P_DELAY`` samples;
- **measurement noise** -- seeded Gaussian noise on what the controller measures;
- **wind** -- a constant force plus a sinusoidal gust along it, on the plant.

The state these need between steps (fault flags, the stuck speed, the current noise draw,
the delay line) lives in a float vector ``X`` made by :func:`new_state` and passed to the
kernels, which allocate nothing.  Each feature's work sits behind a flag of ``P`` so that,
off, the hot path computes exactly what it did before the features existed.

Noise is generated inside the kernel by a counter-based generator (SplitMix64 of the seed
and the draw's index, then Box-Muller): draw ``j`` depends only on ``noise.seed`` and ``j``
(the controller sample, or the integration step when the controller is continuous), so it is
the same whatever ``--every``, the chunking of a long run or the driver (compiled or Python),
and no generator state has to be carried or allocated.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import hot, inlined
from . import params as L
from .base import effective_q
from .params import (
    P_DELAY,
    P_DETECT_T,
    P_FAULT_EFF,
    P_FAULT_KIND,
    P_FAULT_P,
    P_FAULT_T,
    P_FX,
    P_FY,
    P_GUST,
    P_GUST_W,
    P_MAX_RATE,
    P_MOTOR,
    P_N_OMEGA,
    P_N_POS,
    P_N_TILT,
    P_N_VEL,
    P_NOISE,
    P_PCTH,
    P_PERIOD,
    P_PKF1,
    P_PKF2,
    P_PMASS,
    P_PSTH,
    P_REAL,
    P_SEED,
    P_TAU,
    P_WIND,
)

__all__ = ["new_state", "pack_realism", "FAULT_KINDS", "N_X_HEAD", "X_FAULT_ON", "X_DETECTED",
           "X_STUCK", "X_CE1", "X_CE2", "X_PIN1", "X_PIN2", "X_STATUS", "X_NZ", "X_UC", "X_M",
           "X_RING"]

FAULT_LOSS, FAULT_STUCK = 0, 1
FAULT_KINDS = {"loss": FAULT_LOSS, "stuck": FAULT_STUCK}


def pack_realism(scenario, P: np.ndarray) -> np.ndarray:
    """The realism entries of the parameter vector (every loop reads them): the plant's own
    model, motors, faults, sampling and delay, noise, wind, and the flags that keep each
    feature off the hot path while it is off."""
    d = scenario.data
    pl = scenario.plant
    kf = d["plant"]["k_f"] or [d["vehicle"]["k_f"]] * 2
    P[L.P_PMASS], P[L.P_PKF1], P[L.P_PKF2], P[L.P_PR] = pl.mass, kf[0], kf[1], pl.r
    P[L.P_PCTH], P[L.P_PSTH] = math.cos(pl.theta), math.sin(pl.theta)
    mot, fa, c, nz, w = (d["motor"], d["fault"], d["controller"], d["noise"],
                         d["disturbance"])
    P[L.P_TAU], P[L.P_MAX_RATE] = mot["time_constant"], mot["max_rate"]
    P[L.P_FAULT_T], P[L.P_FAULT_P] = fa["time"], fa["propeller"] - 1
    P[L.P_FAULT_KIND], P[L.P_FAULT_EFF] = FAULT_KINDS[fa["kind"]], fa["effectiveness"]
    P[L.P_DETECT_T] = fa["time"] + fa["detection_delay"]
    if c["rate"] > 0:
        P[L.P_PERIOD] = round(1.0 / (c["rate"] * d["sim"]["dt"]))
    elif c["sampled"]:
        P[L.P_PERIOD] = 1
    P[L.P_DELAY] = c["delay"]
    P[L.P_N_POS], P[L.P_N_VEL] = nz["position"], nz["velocity"]
    P[L.P_N_OMEGA], P[L.P_N_TILT], P[L.P_SEED] = nz["omega"], nz["tilt"], nz["seed"]
    P[L.P_FX], P[L.P_FY] = w["force"]
    P[L.P_GUST], P[L.P_GUST_W] = w["gust_amplitude"], 2 * math.pi * w["gust_frequency"]
    motor = mot["time_constant"] > 0
    fault = math.isfinite(fa["time"])
    noise = any(nz[k] > 0 for k in ("position", "velocity", "omega", "tilt"))
    real = motor or (fault and fa["kind"] == "stuck")
    P[L.P_MOTOR] = motor
    P[L.P_REAL] = real
    P[L.P_WIND] = any(w["force"]) or w["gust_amplitude"] > 0
    P[L.P_NOISE] = noise
    P[L.P_MEASURE] = real or noise
    P[L.P_RECX] = motor or math.isfinite(mot["max_rate"]) or fault
    P[L.P_STEPX] = fault or noise
    plant = any(d["plant"][k] is not None for k in ("mass", "k_f", "inertia_top",
                                                   "inertia_bottom", "theta"))
    P[L.P_ANY] = (plant or motor or fault or noise or bool(P[L.P_WIND])
                  or math.isfinite(mot["max_rate"]))
    return P

# layout of the realism state X
X_FAULT_ON, X_DETECTED, X_STUCK = 0, 1, 2   # flags; the speed a stuck propeller holds
X_CE1, X_CE2, X_PIN1, X_PIN2 = 3, 4, 5, 6   # the controller's view: effectiveness, pinned
X_STATUS = 7                                # status of the last controller sample
X_NZ = 8                                    # 8 standard normals of the current draw
X_UC = 16                                   # the controller's latest output (3)
X_M = 20                                    # the measured state (up to 16 entries)
N_X_HEAD = 36
X_RING = N_X_HEAD                           # delay line: 3 (delay + 1) values

# noise channels within a draw
NZ_X, NZ_Y, NZ_VX, NZ_VY, NZ_W1, NZ_W2, NZ_TILT = 0, 1, 2, 3, 4, 5, 6


def new_state(P: np.ndarray) -> np.ndarray:
    """A fresh realism state for the parameter vector P (no fault yet, nothing held)."""
    X = np.zeros(N_X_HEAD + 3 * (int(P[P_DELAY]) + 1))
    X[X_CE1] = X[X_CE2] = 1.0
    return X


#: the realism state of a loop in which nothing has happened (read-only: numba compiles a
#: global array in as a constant), for callers that pose a problem without a run
NO_FAULT = new_state(np.zeros(64))

# --- noise: SplitMix64 of (seed, draw), Box-Muller --------------------------------------

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


@inlined
def _splitmix(z):
    z = z + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@inlined
def _uniform(z):
    """(0, 1), never 0: the top 53 bits plus half a unit."""
    return (float(z >> _S11) + 0.5) * (1.0 / 9007199254740992.0)


@hot
def draw_noise(j, X, P):
    """The 8 standard normals of draw ``j`` into X[X_NZ:X_NZ + 8]."""
    key = _splitmix(np.uint64(np.int64(P[P_SEED])))
    z = _splitmix(key ^ _splitmix(np.uint64(np.int64(j))))
    for i in range(4):
        z = _splitmix(z)
        u1 = _uniform(z)
        z = _splitmix(z)
        u2 = _uniform(z)
        r = math.sqrt(-2.0 * math.log(u1))
        X[X_NZ + 2 * i] = r * math.cos(2.0 * math.pi * u2)
        X[X_NZ + 2 * i + 1] = r * math.sin(2.0 * math.pi * u2)


# --- step bookkeeping ---------------------------------------------------------------------

@hot
def begin_step(k, t, w1c, w2c, s, X, P):
    """Fault flags and noise at the start of step k (time t); w1c, w2c are the commanded
    speeds.  Returns True when the controller takes a sample at this step."""
    if X[X_FAULT_ON] == 0.0 and t >= P[P_FAULT_T]:
        w1, w2 = realised(w1c, w2c, s, X, P)  # before the flag: the speed it sticks at
        X[X_STUCK] = w1 if P[P_FAULT_P] == 0.0 else w2
        X[X_FAULT_ON] = 1.0
    if X[X_DETECTED] == 0.0 and t >= P[P_DETECT_T]:
        X[X_DETECTED] = 1.0
        i = int(P[P_FAULT_P])
        if P[P_FAULT_KIND] == FAULT_LOSS:
            X[X_CE1 + i] = P[P_FAULT_EFF]
            if P[P_FAULT_EFF] == 0.0:
                X[X_PIN1 + i] = 1.0
        else:
            X[X_PIN1 + i] = 1.0
    period = int(P[P_PERIOD])
    sample = period <= 1 or k % period == 0
    if sample and P[P_NOISE] != 0.0:
        draw_noise(k // period if period > 1 else k, X, P)
    return sample


@hot
def deliver(j, X, P, u):
    """Controller sample j has written its output to u; replace it by the output the delay
    line releases now (the first output until ``delay`` samples have passed)."""
    d = int(P[P_DELAY])
    if d == 0:
        return
    for c in range(3):
        X[X_UC + c] = u[c]
    n = d + 1
    if j == 0:
        for slot in range(n):
            for c in range(3):
                X[X_RING + 3 * slot + c] = X[X_UC + c]
    w = j % n
    for c in range(3):
        X[X_RING + 3 * w + c] = X[X_UC + c]
    r = (j - d) % n if j >= d else 0
    for c in range(3):
        u[c] = X[X_RING + 3 * r + c]


# --- the plant ----------------------------------------------------------------------------

@inlined
def realised(w1c, w2c, s, X, P):
    """The speeds the propellers turn at, given the commanded ones: the motor states when a
    lag is on, a stuck propeller's held speed after its fault."""
    w1 = w1c
    w2 = w2c
    if P[P_REAL] == 0.0:
        return w1, w2
    if P[P_MOTOR] != 0.0:
        n = s.shape[0]
        w1 = s[n - 2]
        w2 = s[n - 1]
    if X[X_FAULT_ON] != 0.0 and P[P_FAULT_KIND] == FAULT_STUCK:
        if P[P_FAULT_P] == 0.0:
            w1 = X[X_STUCK]
        else:
            w2 = X[X_STUCK]
    return w1, w2


@inlined
def motor_rate(i, wc, s, X, P):
    """Rate of motor state i towards its command wc: the lag, capped; 0 once stuck."""
    if X[X_FAULT_ON] != 0.0 and P[P_FAULT_KIND] == FAULT_STUCK and P[P_FAULT_P] == i:
        return 0.0
    n = s.shape[0]
    d = (wc - s[n - 2 + i]) / P[P_TAU]
    cap = P[P_MAX_RATE]
    if cap < np.inf and math.isfinite(d):  # never turn a NaN into a finite rate
        d = min(max(d, -cap), cap)
    return d


@inlined
def realised_rates(dw1c, dw2c, w1c, w2c, s, X, P):
    """omega' of the propellers (for FL4's measurement): the motor's rate when a lag is on,
    the commanded one otherwise, 0 for a stuck propeller."""
    d1 = dw1c
    d2 = dw2c
    if P[P_MOTOR] != 0.0:
        d1 = motor_rate(0, w1c, s, X, P)
        d2 = motor_rate(1, w2c, s, X, P)
    elif X[X_FAULT_ON] != 0.0 and P[P_FAULT_KIND] == FAULT_STUCK:
        if P[P_FAULT_P] == 0.0:
            d1 = 0.0
        else:
            d2 = 0.0
    return d1, d2


@inlined
def motor_derivative(w1c, w2c, s, X, P, ds):
    """Derivatives of the appended motor states (when the lag is on)."""
    if P[P_MOTOR] == 0.0:
        return
    n = s.shape[0]
    ds[n - 2] = motor_rate(0, w1c, s, X, P)
    ds[n - 1] = motor_rate(1, w2c, s, X, P)


@inlined
def capped_rate(d, P):
    """A propeller's rate in a plant without lag: |omega'| <= max_rate."""
    cap = P[P_MAX_RATE]
    if cap < np.inf and math.isfinite(d):
        d = min(max(d, -cap), cap)
    return d


@inlined
def plant_columns(cphi, sphi, P, X):
    """The plant's acceleration per unit q_i (its own mass, k_f and theta; a lost
    propeller's thrust scaled by its effectiveness).  Same arithmetic as
    :func:`.base.thrust_columns`, so equal models give equal bits."""
    k1 = P[P_PKF1] / P[P_PMASS]
    k2 = P[P_PKF2] / P[P_PMASS]
    if X[X_FAULT_ON] != 0.0 and P[P_FAULT_KIND] == FAULT_LOSS:
        if P[P_FAULT_P] == 0.0:
            k1 = k1 * P[P_FAULT_EFF]
        else:
            k2 = k2 * P[P_FAULT_EFF]
    ct = P[P_PCTH]
    st = P[P_PSTH]
    return (k1 * (cphi * ct - sphi * st), k1 * (sphi * ct + cphi * st),
            k2 * (cphi * ct + sphi * st), k2 * (sphi * ct - cphi * st))


@inlined
def thrust_q(q1, q2, X, P):
    """The omega^2 that really makes thrust: a lost propeller's scaled by its
    effectiveness (for the split angle of the record)."""
    if X[X_FAULT_ON] != 0.0 and P[P_FAULT_KIND] == FAULT_LOSS:
        if P[P_FAULT_P] == 0.0:
            q1 = q1 * P[P_FAULT_EFF]
        else:
            q2 = q2 * P[P_FAULT_EFF]
    return q1, q2


@inlined
def propeller_plant_motion(t, phi, w1c, w2c, s, X, P, ds):
    """ds[0:4] of a loop that commands propeller speeds (FL3, FL4), realism on: the
    realised speeds' thrust through the plant's own columns at tilt phi, plus the wind."""
    w1, w2 = realised(w1c, w2c, s, X, P)
    q1 = effective_q(w1, P)
    q2 = effective_q(w2, P)
    c1x, c1y, c2x, c2y = plant_columns(math.cos(phi), math.sin(phi), P, X)
    ds[0] = s[2]
    ds[1] = s[3]
    ds[2] = c1x * q1 + c2x * q2
    ds[3] = c1y * q1 + c2y * q2
    add_wind(t, P, ds)


@inlined
def measure_propellers(s, X, P, m, w1, w2, alpha):
    """What the controller of a propeller-speed loop measures, into m: the state with the
    realised speeds at ``w1``, ``w2`` (state indices), plus the noise of every channel."""
    for j in range(s.shape[0]):
        m[j] = s[j]
    if P[P_REAL] != 0.0:
        m[w1], m[w2] = realised(s[w1], s[w2], s, X, P)
    noise_kinematics(m, X, P)
    m[w1], m[w2] = noise_omega(m[w1], m[w2], X, P)
    m[alpha] = noise_tilt(m[alpha], X, P)


@inlined
def add_wind(t, P, ds):
    """The disturbance force (constant plus gust along it) as acceleration of the plant."""
    if P[P_WIND] == 0.0:
        return
    fx = P[P_FX]
    fy = P[P_FY]
    g = P[P_GUST]
    if g != 0.0:
        n = math.hypot(fx, fy)
        s = g * math.sin(P[P_GUST_W] * t) / n
        fx = fx + s * fx
        fy = fy + s * fy
    ds[2] += fx / P[P_PMASS]
    ds[3] += fy / P[P_PMASS]


# --- the controller's side ----------------------------------------------------------------

@inlined
def scale_model(c1x, c1y, c2x, c2y, X):
    """The controller's columns after a detected fault (multiplying by 1.0 is exact)."""
    e1 = X[X_CE1]
    e2 = X[X_CE2]
    return c1x * e1, c1y * e1, c2x * e2, c2y * e2


@inlined
def pin_faulted(X, B, lo, hi):
    """A detected lost or stuck propeller: its input has no effect and is held at 0."""
    if X[X_DETECTED] == 0.0:
        return
    for i in range(2):
        if X[X_PIN1 + i] != 0.0:
            B[0, i] = 0.0
            B[1, i] = 0.0
            lo[i] = 0.0
            hi[i] = 0.0


@inlined
def noise_kinematics(m, X, P):
    """Noise on the measured position and velocity (states 0..3 of every loop)."""
    if P[P_NOISE] == 0.0:
        return
    sp = P[P_N_POS]
    sv = P[P_N_VEL]
    m[0] += sp * X[X_NZ + NZ_X]
    m[1] += sp * X[X_NZ + NZ_Y]
    m[2] += sv * X[X_NZ + NZ_VX]
    m[3] += sv * X[X_NZ + NZ_VY]


@inlined
def noise_omega(w1, w2, X, P):
    if P[P_NOISE] == 0.0:
        return w1, w2
    so = P[P_N_OMEGA]
    return w1 + so * X[X_NZ + NZ_W1], w2 + so * X[X_NZ + NZ_W2]


@inlined
def noise_tilt(a, X, P):
    if P[P_NOISE] == 0.0:
        return a
    return a + P[P_N_TILT] * X[X_NZ + NZ_TILT]

