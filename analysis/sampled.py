"""The real loop sampled, delayed and with motor lag: where it loses stability.

Built on the linearised loop about the orbit (:class:`~tiltalloc.analysis.realloop.RealLoop`: the
plant ``y' = A_p y + B_p du`` in the rotating frame and the linearised control law ``du = K y``).
In that frame the linearised plant is time-invariant and its inputs (speed and tilt rates, or
omega^2) do not depend on the frame, so holding them over a sample is exactly a zero-order
hold of this LTI plant.

* **Sampled data and delay** (``controller.rate``, ``controller.delay``): the plant
  discretised with ZOH by ``control.sample_system`` at the period ``1/rate``; the control law
  applied ``k`` samples late through a chain of ``k`` unit delays (``z^-k``, exact -- no Padé
  approximant); stable when every eigenvalue of the closed loop is inside the unit circle.
* **Motor lag** (``motor.time_constant`` tau): the propeller follows the commanded speed with
  ``omega' = (omega_cmd - omega)/tau`` and the controller measures the real speed.  To first
  order that is a lag ``1/(tau s + 1)`` on each propeller input, whatever the loop (FL3's
  omega', FL4's omega'', the gait plan's omega^2); the tilt input has none.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import control
import numpy as np

from .boundary import first_loss, lowest_stable
from .realloop import RealLoop

__all__ = ["sampled_closed_loop", "sampled_stable", "largest_stable_delay",
           "lowest_stable_rate", "motor_lag_closed_loop", "motor_lag_boundary",
           "realism_predictions"]


def sampled_closed_loop(rl: RealLoop, rate: float, delay: int = 0) -> np.ndarray:
    """Closed-loop matrix of the sampled loop: state ``(y[n], u[n-1], .., u[n-k])``."""
    n, m = rl.B_p.shape
    Phi, Gam = _zoh(rl, rate)
    if delay == 0:
        with np.errstate(all="ignore"):  # inf where the ZOH overflowed (see _radius)
            return Phi + Gam @ rl.K
    N = n + delay * m
    M = np.zeros((N, N))
    M[:n, :n] = Phi
    M[:n, n + (delay - 1) * m:] = Gam          # the oldest command reaches the plant
    M[n:n + m, :n] = rl.K                      # u[n] = K y[n] enters the chain
    for j in range(1, delay):                  # shift the chain by one sample
        M[n + j * m:n + (j + 1) * m, n + (j - 1) * m:n + j * m] = np.eye(m)
    return M


def _zoh(rl: RealLoop, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation of the plant at ``rate`` (``control.sample_system``), kept on the
    RealLoop: the delay scan reuses one rate many times."""
    cache = rl.__dict__.setdefault("_zoh", {})
    if rate not in cache:
        n, m = rl.B_p.shape
        plant = control.ss(rl.A_p, rl.B_p, np.eye(n), np.zeros((n, m)))
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            # a long sample period overflows exp(A T): the loop is judged unstable there
            # (_radius), not a RuntimeWarning on the user's terminal
            warnings.simplefilter("ignore", RuntimeWarning)
            d = control.sample_system(plant, 1.0 / rate, method="zoh")
        cache[rate] = (np.asarray(d.A), np.asarray(d.B))
    return cache[rate]


def _radius(M: np.ndarray) -> float:
    """Spectral radius; infinite where the discretisation overflowed (a sample period so
    long that exp(A T) is past the float range: not a loop that rate can stabilise)."""
    if not np.all(np.isfinite(M)):
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(M))))


# a mode on the stability boundary already (the split mode of pinv: eigenvalue 0, or 1 once
# sampled) neither grows nor decays; it is not what sampling or a lag destabilises
MARGINAL = 1e-7


def sampled_stable(rl: RealLoop, rate: float, delay: int = 0, tol: float = MARGINAL) -> bool:
    """Whether no mode of the sampled, delayed loop grows (``|z| < 1 + tol``)."""
    return _radius(sampled_closed_loop(rl, rate, delay)) < 1.0 + tol


def largest_stable_delay(rl: RealLoop, rate: float = 100.0, k_max: int = 400) -> int | None:
    """Largest number of samples of delay at ``rate`` [Hz] with the loop still stable
    (-1: unstable even without delay; None: stable up to ``k_max``)."""
    if not sampled_stable(rl, rate, 0):
        return -1
    for k in range(1, k_max + 1):
        if not sampled_stable(rl, rate, k):
            return k - 1
    return None


def lowest_stable_rate(rl: RealLoop, lo: float = 0.01, hi: float = 1e4,
                       rel: float = 1e-3) -> float:
    """Lowest controller rate [Hz] (no delay) with the sampled loop stable: bisection in log
    rate between an unstable and a stable rate (scanned first, so a stable window below an
    unstable one is not missed silently: the highest unstable rate found bounds it)."""
    return lowest_stable(lambda f: sampled_stable(rl, f), np.geomspace(lo, hi, 40), rel)


def motor_lag_closed_loop(rl: RealLoop, tau: float, lagged: list[int]) -> np.ndarray:
    """Closed loop with a first-order lag ``1/(tau s + 1)`` on the inputs ``lagged``."""
    n, m = rl.B_p.shape
    k = len(lagged)
    N = n + k
    A = np.zeros((N, N))
    A[:n, :n] = rl.A_p
    free = [i for i in range(m) if i not in lagged]
    A[:n, :n] += rl.B_p[:, free] @ rl.K[free]
    for j, i in enumerate(lagged):
        A[:n, n + j] = rl.B_p[:, i]            # the plant gets the lagged input
        A[n + j, :n] = rl.K[i] / tau           # z' = (K_i y - z) / tau
        A[n + j, n + j] = -1.0 / tau
    return A


def motor_lag_boundary(rl: RealLoop, lagged: list[int], lo: float = 1e-4, hi: float = 10.0,
                       rel: float = 1e-4) -> float:
    """The smallest motor time constant [s] at which the loop loses stability (inf: none
    below ``hi``).  Scanned upwards first: stability need not come back monotonically -- FL3
    with ``nullspace`` is unstable for tau between about 1 and 3 s and stable again above."""
    def stable(tau):
        return bool(np.max(np.linalg.eigvals(motor_lag_closed_loop(rl, tau, lagged)).real)
                    < MARGINAL)

    return first_loss(stable, np.geomspace(lo, hi, 300), rel)


def realism_predictions(rl: RealLoop, lagged: list[int], rate: float = 100.0
                        ) -> dict[str, Any]:
    """The three boundaries the realism keys are checked against."""
    k = largest_stable_delay(rl, rate)
    return {"rate_Hz": rate,
            "largest_stable_delay_samples": k,
            "largest_stable_delay_s": None if k is None or k < 0 else k / rate,
            "lowest_stable_rate_Hz": lowest_stable_rate(rl),
            "motor_lag_boundary_s": motor_lag_boundary(rl, lagged),
            "lagged_inputs": [rl.input_names[i] for i in lagged],
            "how": "ZOH (control.sample_system) of the rotating-frame linearised plant, the "
                   "control law through a z^-k chain; motors: 1/(tau s + 1) on each "
                   "propeller input, the loop's eigenvalues",
            "scope": "on the orbit: eigenvalues of the loop linearised about it, a "
                     "small-perturbation statement; not simulated from the scenario's start "
                     "(the Floquet margins' simulated_from_start is)"}
