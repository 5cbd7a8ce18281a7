"""The circular reference of the paper (section 4) with analytic derivatives up to snap.

Centre (R, 0), start at the origin, clockwise seen from +z in the project's convention::

    x_r = R - R cos(Omega t),   y_r = -R sin(Omega t),   Omega = V / R

so that the direction from the vehicle on the circle to the centre is Omega t, which is what
the gait plan phi(t) = Omega t (eq. 18) points at.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CircleReference"]


@dataclass(frozen=True)
class CircleReference:
    """Circle of radius ``radius`` flown at constant ``speed`` from the origin."""

    radius: float = 10.0
    speed: float = 10.0

    @property
    def omega(self) -> float:
        """Angular rate Omega = V / R of the reference (rad/s)."""
        return self.speed / self.radius

    def centre(self) -> np.ndarray:
        return np.array([self.radius, 0.0])

    def centre_direction(self, t):
        """Direction from the reference point to the centre, beta(t) = Omega t."""
        return self.omega * np.asarray(t, dtype=float)

    def evaluate(self, t) -> np.ndarray:
        """Position and its first four derivatives.

        Returns an array of shape ``(5, 2) + shape(t)``: rows are position, velocity,
        acceleration, jerk and snap; columns x and y.
        """
        t = np.asarray(t, dtype=float)
        R, W = self.radius, self.omega
        c, s = np.cos(W * t), np.sin(W * t)
        return np.array([
            [R - R * c, -R * s],
            [R * W * s, -R * W * c],
            [R * W**2 * c, R * W**2 * s],
            [-R * W**3 * s, R * W**3 * c],
            [-R * W**4 * c, -R * W**4 * s],
        ])

    def position(self, t) -> np.ndarray:
        return self.evaluate(t)[0]

