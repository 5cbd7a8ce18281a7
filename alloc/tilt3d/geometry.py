"""Rotor geometries of the 3-D vehicles: rotors, the hover state, and the rank check.

A geometry is a rigid body (mass, inertia) with rotors (design section 10).  Rotor i has a
``position`` r_i (body frame, m), a thrust ``axis`` n_i at zero tilt, a ``spin`` s_i = +-1,
an optional ``tilt_axis`` a_i (absent: a fixed rotor) and its K_F, K_M.  With w_i = omega_i^2
(signed: the simulator integrates omega |omega|) and u_i = Rot(a_i, alpha_i) n_i, it gives the
force K_F w_i u_i and the torque r_i x K_F w_i u_i - K_M s_i w_i u_i.

Nothing here is compiled: the kernels read a geometry packed into the loop's parameter vector
(:func:`tiltalloc.alloc.tilt3d.model.pack`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import ConfigError

__all__ = ["Rotor", "Geometry", "GRAVITY", "MAX_ROTORS", "rotation", "geometry_from_section"]

GRAVITY = 9.8
"""m/s^2, along -z of the world frame (design section 10; the simulator's value)."""
MAX_ROTORS = 12


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about the unit ``axis`` by ``angle``."""
    a = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class Rotor:
    """One rotor: where it sits, where it thrusts, which way it spins, how it tilts."""

    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    spin: int
    k_f: float
    k_m: float
    tilt_axis: tuple[float, float, float] | None = None

    @property
    def tilts(self) -> bool:
        return self.tilt_axis is not None

    def direction(self, alpha: float = 0.0) -> np.ndarray:
        """u_i(alpha): the thrust direction at tilt ``alpha``."""
        n = np.asarray(self.axis, dtype=float)
        return n if self.tilt_axis is None else rotation(self.tilt_axis, alpha) @ n


@dataclass(frozen=True)
class Geometry:
    """A rigid body with rotors: mass [kg], inertia [kg m^2] (3 x 3, body frame), rotors."""

    mass: float
    inertia: np.ndarray
    rotors: tuple[Rotor, ...]

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @property
    def n_tilts(self) -> int:
        return sum(r.tilts for r in self.rotors)

    @property
    def n_inputs(self) -> int:
        """The allocation problem's inputs: one w' per rotor, one alpha' per tilting rotor."""
        return self.n_rotors + self.n_tilts

    def wrench_map(self, w: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """d(F, tau)/d(w, alpha) in the body frame: the 6 x n map J is made of."""
        W = np.zeros((6, self.n_inputs))
        k = self.n_rotors
        for i, r in enumerate(self.rotors):
            a = alpha[self.tilt_index(i)] if r.tilts else 0.0
            u = r.direction(a)
            p = np.asarray(r.position, dtype=float)
            W[:3, i] = r.k_f * u
            W[3:, i] = np.cross(p, r.k_f * u) - r.k_m * r.spin * u
            if r.tilts:
                du = np.cross(np.asarray(r.tilt_axis), u) * w[i]
                W[:3, k] = r.k_f * du
                W[3:, k] = np.cross(p, r.k_f * du) - r.k_m * r.spin * du
                k += 1
        return W

    def tilt_index(self, i: int) -> int:
        """Index into alpha of rotor i (which must tilt)."""
        return sum(r.tilts for r in self.rotors[:i])

    def hover(self) -> np.ndarray:
        """The w >= 0 of the hover actuator state at zero tilt, level: F w = m g e_z and
        T w = 0 (a ConfigError when no w >= 0 does it).  Solved once per geometry."""
        w, err = self._hover
        if err is not None:
            raise err
        return w.copy()

    def hover_or_ones(self) -> np.ndarray:
        """:meth:`hover`, or ones where the geometry cannot hover (a scale, not a state)."""
        w, err = self._hover
        return np.ones(self.n_rotors) if err is not None else w.copy()

    @cached_property
    def _hover(self) -> tuple[np.ndarray | None, ConfigError | None]:
        try:
            return self._solve_hover(), None
        except ConfigError as exc:
            return None, exc

    def _solve_hover(self) -> np.ndarray:
        zero = np.zeros(self.n_tilts)
        M = self.wrench_map(np.zeros(self.n_rotors), zero)[:, :self.n_rotors]
        target = np.array([0.0, 0.0, self.mass * GRAVITY, 0.0, 0.0, 0.0])
        scale = np.abs(M).max(axis=1)
        scale[scale == 0.0] = 1.0
        Ms, ts = M / scale[:, None], target / scale
        w = np.linalg.lstsq(Ms, ts, rcond=None)[0]  # the minimum-norm hover: w >= 0 mostly
        if np.any(w < 0.0):
            from scipy.optimize import nnls  # deferred: only an unusual geometry needs it

            w = nnls(Ms, ts)[0]
        res = float(np.linalg.norm(Ms @ w - ts))
        if res > 1e-9 * self.mass * GRAVITY / scale[2] or np.any(w < 0.0):
            raise ConfigError("the rotor geometry cannot hover at zero tilt: no omega^2 >= 0 "
                              "gives thrust m g along body z with zero torque")
        return w

    def check_full_rank(self) -> None:
        """Refuse a geometry whose J cannot have rank 6 anywhere (one line: the rank, and the
        force/torque directions it cannot produce)."""
        rng = np.random.default_rng(0)
        best, W_best = -1, None
        w_h = np.abs(self.hover_or_ones())
        for k in range(8):  # hover, then random states: rank 6 anywhere is enough
            alpha = np.zeros(self.n_tilts) if k == 0 else rng.uniform(-1.0, 1.0, self.n_tilts)
            w = w_h * (1.0 if k == 0 else rng.uniform(0.5, 1.5, self.n_rotors))
            W = self.wrench_map(w, alpha)
            W = W / np.maximum(np.abs(W).max(axis=1, keepdims=True), 1e-300)
            s = np.linalg.svd(W, compute_uv=False)
            rank = int(np.sum(s > 1e-10 * s[0])) if s.size and s[0] > 0 else 0
            if rank > best:
                best, W_best = rank, W
            if rank == 6:
                return
        U, s, _ = np.linalg.svd(W_best)
        missing = U[:, best:]
        names = ("force x", "force y", "force z", "torque x", "torque y", "torque z")
        dirs = []
        for c in missing.T:
            c = c / np.abs(c).max()
            terms = [f"{v:+.2g} {names[i]}" if abs(abs(v) - 1) > 1e-9 else
                     f"{'+' if v > 0 else '-'}{names[i]}"
                     for i, v in enumerate(c) if abs(v) > 1e-9]
            dirs.append(" ".join(terms).lstrip("+"))
        raise ConfigError(f"the rotor geometry gives J of rank {best} at most, and the loop "
                          f"tracks 6 outputs (position and attitude): it cannot produce "
                          + "; ".join(dirs))



def _vec3(v: Any, what: str, unit: bool = False) -> tuple[float, float, float]:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{what} = {v!r} is not valid: expected 3 finite numbers")
    if unit:
        n = float(np.linalg.norm(a))
        if n == 0.0:
            raise ConfigError(f"{what} = {v!r} is not valid: expected a nonzero direction")
        a = a / n
    return (float(a[0]), float(a[1]), float(a[2]))


ROTOR_KEYS = ("position", "axis", "spin", "tilt_axis", "k_f", "k_m")


def geometry_from_section(vehicle: dict[str, Any]) -> Geometry:
    """The geometry of a validated ``[vehicle]`` table with its ``[[vehicle.rotor]]`` list."""
    rotors_in = vehicle.get("rotor")
    if not isinstance(rotors_in, list) or not rotors_in:
        raise ConfigError("a 3-D vehicle needs [[vehicle.rotor]] tables (at least one rotor; "
                          "start from a built-in with base = \"tiltrotor\")")
    if len(rotors_in) > MAX_ROTORS:
        raise ConfigError(f"{len(rotors_in)} [[vehicle.rotor]] tables: at most {MAX_ROTORS} "
                          "rotors are accepted")
    rotors = []
    for i, t in enumerate(rotors_in, start=1):
        where = f"vehicle.rotor[{i}]"
        if not isinstance(t, dict):
            raise ConfigError(f"{where} must be a table with keys {', '.join(ROTOR_KEYS)}")
        for k in t:
            if k not in ROTOR_KEYS:
                raise ConfigError(f"unknown key {where}.{k}; a rotor accepts: "
                                  + ", ".join(ROTOR_KEYS))
        for k in ("position", "axis", "spin"):
            if k not in t:
                raise ConfigError(f"{where} lacks the key {k}")
        spin = t["spin"]
        if isinstance(spin, bool) or spin not in (-1, 1):
            raise ConfigError(f"{where}.spin = {spin!r} is not valid: expected 1 or -1")
        kf = t.get("k_f", vehicle["k_f"])
        km = t.get("k_m", vehicle["k_m"])
        for name, v in (("k_f", kf), ("k_m", km)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v >= 0.0) or (name == "k_f" and v == 0.0):
                raise ConfigError(f"{where}.{name} = {v!r} is not valid: expected a finite "
                                  f"number {'> 0' if name == 'k_f' else '>= 0'}")
        tilt = t.get("tilt_axis")
        rotors.append(Rotor(_vec3(t["position"], f"{where}.position"),
                            _vec3(t["axis"], f"{where}.axis", unit=True), int(spin),
                            float(kf), float(km),
                            None if tilt is None else _vec3(tilt, f"{where}.tilt_axis",
                                                            unit=True)))
    inertia = np.diag(np.asarray(vehicle["inertia"], dtype=float))
    return Geometry(float(vehicle["mass"]), inertia, tuple(rotors))
