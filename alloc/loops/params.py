"""The kernels' parameter vector ``P``: its layout (the ``P_*`` indices) and its packing.

The compiled loops read the scenario as one flat float vector (numba reads an index into a
contiguous array at no cost; the layout is fixed here, in one place).  Each loop packs its
own vector with ``pack(scenario)`` in its module (:meth:`LoopSpec.pack`): the entries every
loop reads come from :func:`pack_shared` (vehicle model, omega limits, saturation) and
:func:`tiltalloc.alloc.loops.realism.pack_realism` (plant model, motors, faults, sampling,
noise, wind), the loop's gains and own options from the loop.  An entry a loop does not read
stays 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["N_PARAMS", "SAT_NONE", "SAT_CLAMP", "SAT_CLIP", "SATURATION_MODELS", "new_vector",
           "pack_shared", "pack_gains", "pack_rate_limits"]

# --- the layout ----------------------------------------------------------------------------
P_MASS, P_KF, P_THETA, P_R = 0, 1, 2, 3
P_K1, P_K2, P_K3, P_K4 = 6, 7, 8, 9
P_WMIN, P_WMAX, P_GAMMA, P_SAT, P_EQ27 = 10, 11, 12, 13, 14
P_HOLD1, P_HOLD2, P_TILT_RATE = 15, 16, 17
P_CTH, P_STH = 18, 19  # cos(theta), sin(theta), precomputed for the hot path
# the plant's own model ([plant] overrides; equal to the controller's [vehicle] by default)
P_PMASS, P_PKF1, P_PKF2, P_PR, P_PCTH, P_PSTH = 20, 21, 22, 23, 24, 25
# motors, faults, sampling, noise, wind (alloc/loops/realism.py; all off by default)
P_TAU, P_MAX_RATE = 26, 27
P_FAULT_T, P_FAULT_P, P_FAULT_KIND, P_FAULT_EFF, P_DETECT_T = 28, 29, 30, 31, 32
P_PERIOD, P_DELAY = 33, 34  # controller period in integration steps (0: continuous), delay
P_N_POS, P_N_VEL, P_N_OMEGA, P_N_TILT, P_SEED = 35, 36, 37, 38, 39
P_FX, P_FY, P_GUST, P_GUST_W = 40, 41, 42, 43
# flags (1.0 on) that keep every feature's work out of the hot path while it is off
P_MOTOR, P_REAL, P_WIND, P_NOISE, P_MEASURE, P_RECX, P_STEPX = 44, 45, 46, 47, 48, 49, 50
P_ANY = 51  # any realism feature on: the loops take their realism path (else the paper's)
N_PARAMS = 64

SAT_NONE, SAT_CLAMP, SAT_CLIP = 0, 1, 2
SATURATION_MODELS = {"none": SAT_NONE, "clamp": SAT_CLAMP, "clip": SAT_CLIP}


# --- the packing ---------------------------------------------------------------------------

def new_vector() -> np.ndarray:
    """An all-zero parameter vector."""
    return np.zeros(N_PARAMS)


def pack_shared(scenario: Any, P: np.ndarray) -> np.ndarray:
    """The entries every loop reads: the controller's vehicle model (mass, K_F, theta, the
    inertia ratio r, cos and sin theta), the omega limits and the plant's saturation model."""
    d = scenario.data
    veh = scenario.vehicle
    P[P_MASS], P[P_KF], P[P_THETA], P[P_R] = veh.mass, veh.k_f, veh.theta, veh.r
    lim = d["limits"]
    P[P_WMIN], P[P_WMAX] = lim["omega_min"], lim["omega_max"]
    P[P_SAT] = SATURATION_MODELS[d["plant"]["saturation"]]
    P[P_CTH], P[P_STH] = math.cos(veh.theta), math.sin(veh.theta)
    return P


def pack_gains(scenario: Any, P: np.ndarray) -> np.ndarray:
    """``controller.gains`` into ``P_K1 ...`` (as many as the loop's order)."""
    gains = scenario.data["controller"]["gains"]
    P[P_K1:P_K1 + len(gains)] = gains
    return P


def pack_rate_limits(scenario: Any, P: np.ndarray) -> np.ndarray:
    """The rate bounds of the loops whose inputs are rates: ``limits.rate_gain`` (gamma of
    ``omega' >= -gamma (omega - omega_min)``) and ``limits.tilt_rate``."""
    lim = scenario.data["limits"]
    P[P_GAMMA], P[P_TILT_RATE] = lim["rate_gain"], lim["tilt_rate"]
    return P
