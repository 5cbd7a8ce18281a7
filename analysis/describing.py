"""Describing-function analysis, per channel (the others closed linearly).

python-control's ``describing_function_response``; the one-sided saturation's bias term is
ignored (the standard first-harmonic approximation).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import control
import numpy as np

from .satmodel import SaturatedModel

__all__ = ["OneSidedSaturation", "nonlinearity", "describing_function_analysis"]


class OneSidedSaturation:
    """``clip(x, lower, upper)`` as a plain callable: python-control integrates its first
    harmonic numerically (its own saturation class assumes symmetry for the analytic DF)."""

    def __init__(self, lower: float, upper: float):
        self.lower, self.upper = float(lower), float(upper)

    def __call__(self, x):
        return np.clip(x, self.lower, self.upper)


def nonlinearity(model: SaturatedModel, i: int):
    """Channel i's normalised saturation as python-control wants it."""
    lo, hi = model.lower[i], model.upper[i]
    if abs(lo + 1.0) < 1e-12 and abs(hi - 1.0) < 1e-12:
        return control.saturation_nonlinearity(1.0)
    return OneSidedSaturation(lo, hi if math.isfinite(hi) else 1e12)


def describing_function_analysis(model: SaturatedModel, amplitudes=None, omega=None
                                 ) -> list[dict[str, Any]]:
    """Predicted limit cycles per channel: ``H(jw) = -1/N(A)``, A in physical units."""
    A = np.logspace(0.0, 3.0, 150) if amplitudes is None else np.asarray(amplitudes)
    w = np.logspace(-3, 3, 1500) if omega is None else np.asarray(omega)
    out = []
    for i, name in enumerate(model.channel_names):
        H = model.channel_loop(i)
        F = nonlinearity(model, i)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # poles on the imaginary axis: a Nyquist warning
            resp = control.describing_function_response(H, F, A, omega=w, warn_nyquist=False)
        cycles = []
        for amp, freq in resp.intersections:
            N = complex(control.describing_function(F, [amp])[0])
            # a limit cycle is stable if increasing A moves -1/N out of the encircled region;
            # for the intersection with a conditionally stable loop it is the unstable kind
            cycles.append({"amplitude": float(amp) * float(model.scale[i]),
                           "amplitude_normalised": float(amp), "frequency": float(freq),
                           "N": float(N.real)})
        out.append({"channel": name, "limit_cycles": cycles,
                    "predicted": bool(cycles), "open_loop_unstable_poles": int(np.sum(
                        np.linalg.eigvals(control.ss(H).A).real > 1e-9))})
    return out


