"""The paper's circle (section 4): radius R flown at speed V, Omega = V / R.

With the default centre (R, 0) and direction +1 it starts at the origin::

    x_r = c_x - R cos(Omega t),   y_r = c_y - direction R sin(Omega t)

(the paper's x_r = R - R cos Omega t, y_r = -R sin Omega t); direction -1 is its mirror.
The acceleration points at the centre, ``beta = direction Omega t``: the gait plan's
phi(t) = Omega t (eq. 18).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError
from .base import Reference, register_reference

__all__ = ["CircleReference"]


@register_reference("circle")
@dataclass(frozen=True)
class CircleReference(Reference):
    """Circle of radius ``radius`` flown at constant ``speed``."""

    radius: float = 10.0
    speed: float = 10.0
    centre_xy: tuple[float, float] | None = None
    direction: int = 1

    keys = {
        "radius": ("float+", 10.0, "circle radius R [m]"),
        "speed": ("float+", 10.0, "speed V along the circle [m/s]"),
        "centre": ("floats2", None, "centre [m]; default (radius, 0): start at the origin"),
        "direction": ("sign", 1, "+1: the paper's sense, -1: its mirror"),
    }

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ConfigError(f"reference.direction={self.direction!r} is not valid: "
                              "expected 1 or -1")

    @classmethod
    def from_section(cls, section: dict[str, Any]) -> CircleReference:
        c = section.get("centre")
        return cls(float(section.get("radius", 10.0)), float(section.get("speed", 10.0)),
                   None if c is None else (float(c[0]), float(c[1])),
                   int(section.get("direction", 1)))

    @property
    def omega(self) -> float:
        """Angular rate Omega = V / R of the reference (rad/s)."""
        return self.speed / self.radius

    @property
    def period(self) -> float:
        return 2.0 * math.pi / self.omega

    def centre(self) -> np.ndarray:
        return np.array(self.centre_xy if self.centre_xy is not None else (self.radius, 0.0))

    def centre_direction(self, t):
        """Direction from the reference point to the centre, beta(t) = direction Omega t."""
        return self.direction * self.omega * np.asarray(t, dtype=float)

    def evaluate(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        R, W, d = self.radius, self.omega, float(self.direction)
        cx, cy = self.centre()
        c, s = np.cos(W * t), np.sin(W * t)
        return np.array([
            [cx - R * c, cy - d * R * s],
            [R * W * s, -d * R * W * c],
            [R * W**2 * c, d * R * W**2 * s],
            [-R * W**3 * s, d * R * W**3 * c],
            [-R * W**4 * c, -d * R * W**4 * s],
        ])

    def fourier_coefficients(self):
        return (self.omega, self.centre(),
                np.array([[-self.radius, 0.0, 0.0, -self.direction * self.radius]]))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "circle", "radius": self.radius, "speed": self.speed,
                "centre": [float(v) for v in self.centre()], "direction": self.direction}
