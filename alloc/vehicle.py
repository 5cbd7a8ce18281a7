"""The planar tilt vehicle of the paper (eq. 1-5) and its constants.

Two propellers sit on a top disc at +-theta from the disc's mid direction.  Tilting the
top disc by alpha yaws the bottom disc by psi = -r alpha (conservation of angular
momentum, eq. 2), so the mid line of the two thrusts points along phi = (1 - r) alpha.
With q = (omega1^2, omega2^2) the acceleration is a = (1/m) R(phi) J_theta q (eq. 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Vehicle"]


@dataclass(frozen=True)
class Vehicle:
    """Constants of the tilt vehicle.

    Parameters
    ----------
    mass : float
        Vehicle mass m (the paper gives none; the project's default is 1.0).
    k_f : float
        Thrust coefficient K_F of both propellers, F_i = K_F omega_i^2.
    inertia_top, inertia_bottom : float
        Rotational inertias I_T and I_B of the two discs.
    theta : float
        Half angle between the propellers (the paper's theta = pi/6).
    """

    mass: float = 1.0
    k_f: float = 0.001
    inertia_top: float = 0.001
    inertia_bottom: float = 0.002
    theta: float = math.pi / 6

    @property
    def r(self) -> float:
        """Yaw coupling r = I_T / I_B (psi = -r alpha)."""
        return self.inertia_top / self.inertia_bottom

    def mid_line(self, alpha):
        """Direction phi = psi + alpha = (1 - r) alpha of the mid line of the thrusts."""
        return (1.0 - self.r) * np.asarray(alpha, dtype=float)

    def j_theta(self) -> np.ndarray:
        """J_theta = diag(cos theta, sin theta) [[K_F, K_F], [K_F, -K_F]] (eq. 5)."""
        c, s, k = math.cos(self.theta), math.sin(self.theta), self.k_f
        return np.array([[k * c, k * c], [k * s, -k * s]])

    def effectiveness(self, phi: float) -> np.ndarray:
        """The 2x2 map q -> a = (1/m) R(phi) J_theta q."""
        c, s = math.cos(phi), math.sin(phi)
        return np.array([[c, -s], [s, c]]) @ self.j_theta() / self.mass

    def acceleration(self, phi: float, q) -> np.ndarray:
        """Acceleration produced by the squared speeds q at mid-line direction phi."""
        return self.effectiveness(phi) @ np.asarray(q, dtype=float)

    def split_angle(self, q) -> np.ndarray:
        """Angle of the net thrust from the mid line: tan d = tan theta (q1 - q2)/(q1 + q2)."""
        q = np.asarray(q, dtype=float)
        return np.arctan2(math.sin(self.theta) * (q[..., 0] - q[..., 1]),
                          math.cos(self.theta) * (q[..., 0] + q[..., 1]))
