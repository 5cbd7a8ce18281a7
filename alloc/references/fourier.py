"""Any smooth closed path as a Fourier series of period T (Omega = 2 pi / T)::

    x(t) = c_x + sum_k cos_x[k] cos(k Omega t) + sin_x[k] sin(k Omega t),  k = 1..K

and likewise y.  An ellipse of semi-axes a (x) and b (y) starting at the origin is
``centre = a, 0``, ``cos_x = -a``, ``sin_y = -b``; the paper's circle is the same with
a = b = R and T = 2 pi R / V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from .base import Reference, register_reference

__all__ = ["FourierReference"]

_LISTS = ("cos_x", "sin_x", "cos_y", "sin_y")


@register_reference("fourier")
@dataclass(frozen=True)
class FourierReference(Reference):
    """A periodic path given by its Fourier coefficients (harmonics 1..K)."""

    period_s: float = 2.0 * math.pi
    centre_xy: tuple[float, float] = (0.0, 0.0)
    coef: np.ndarray = field(default_factory=lambda: np.zeros((1, 4)))

    keys = {
        "period": ("float+", 2.0 * math.pi, "period T [s]; Omega = 2 pi / T"),
        "centre": ("floats2", (0.0, 0.0), "constant term (c_x, c_y) [m]"),
        "cos_x": ("floats*", None, "cos(k Omega t) coefficients of x, k = 1..K [m]"),
        "sin_x": ("floats*", None, "sin(k Omega t) coefficients of x [m]"),
        "cos_y": ("floats*", None, "cos(k Omega t) coefficients of y [m]"),
        "sin_y": ("floats*", None, "sin(k Omega t) coefficients of y [m]"),
    }

    @classmethod
    def from_section(cls, section: dict[str, Any]) -> FourierReference:
        period = float(section.get("period", 2.0 * math.pi))
        if not period > 0 or not math.isfinite(period):
            raise ConfigError(f"reference.period={period!r} is not valid: expected a "
                              "finite number > 0")
        given = {k: list(section[k]) for k in _LISTS if section.get(k) is not None}
        if not given:
            raise ConfigError("a fourier reference needs at least one of reference."
                              + ", reference.".join(_LISTS))
        lengths = {k: len(v) for k, v in given.items()}
        if len(set(lengths.values())) > 1:
            raise ConfigError("reference coefficient lists must have equal length, got "
                              + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
        K = next(iter(lengths.values()))
        coef = np.zeros((K, 4))
        for j, k in enumerate(_LISTS):
            if k in given:
                coef[:, j] = given[k]
        c = section.get("centre", (0.0, 0.0))
        return cls(period, (float(c[0]), float(c[1])), coef)

    @property
    def period(self) -> float:
        return self.period_s

    def evaluate(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        W = self.omega
        out = np.zeros((5, 2) + t.shape)
        out[0, 0] += self.centre_xy[0]
        out[0, 1] += self.centre_xy[1]
        for k in range(self.coef.shape[0]):
            kw = (k + 1) * W
            c, s = np.cos(kw * t), np.sin(kw * t)
            for col, (a, b) in enumerate(((self.coef[k, 0], self.coef[k, 1]),
                                          (self.coef[k, 2], self.coef[k, 3]))):
                p = a * c + b * s          # the harmonic
                q = -a * s + b * c         # its derivative / kw
                out[0, col] += p
                out[1, col] += kw * q
                out[2, col] -= kw**2 * p
                out[3, col] -= kw**3 * q
                out[4, col] += kw**4 * p
        return out

    def fourier_coefficients(self):
        return self.omega, np.array(self.centre_xy, dtype=float), self.coef.copy()

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "fourier", "period": self.period_s,
                "centre": list(self.centre_xy),
                **{k: self.coef[:, j].tolist() for j, k in enumerate(_LISTS)}}
