"""The reference interface: a smooth periodic path with analytic derivatives up to snap.

The loops need more than the path: the tilt preference and the gait plan point the thrusts'
mid line along the reference acceleration, whose direction is ``beta(t)``.  On the circle
``beta = Omega t`` (the paper's eq. 18); on any path it follows from the acceleration ``a``,
jerk ``j`` and snap ``s``::

    beta = atan2(a_y, a_x),  beta' = (a x j) / |a|^2,
    beta'' = (a x s) / |a|^2 - 2 beta' (a . j) / |a|^2

This vehicle has no gravity and no drag: where ``a`` vanishes the path needs zero thrust and
the effectiveness is singular, so a path whose ``|a|`` falls below a small fraction of its
peak anywhere on a period is refused (:meth:`Reference.check_flyable`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError

__all__ = ["Reference", "register_reference", "get_reference_kind", "REFERENCE_KINDS",
           "FLYABLE_FRACTION"]

# |a| below this fraction of its peak over a period counts as vanishing acceleration
FLYABLE_FRACTION = 1e-3

REFERENCE_KINDS: dict[str, type[Reference]] = {}


def register_reference(kind: str) -> Callable[[type[Reference]], type[Reference]]:
    """Class decorator registering a reference kind under ``reference.kind = kind``."""

    def deco(cls: type[Reference]) -> type[Reference]:
        cls.kind = kind
        REFERENCE_KINDS[kind] = cls
        return cls

    return deco


def get_reference_kind(kind: str) -> type[Reference]:
    try:
        return REFERENCE_KINDS[kind]
    except KeyError:
        raise ConfigError(f"reference.kind={kind!r} is not valid: expected one of "
                          + ", ".join(REFERENCE_KINDS)) from None


class Reference(ABC):
    """A periodic reference path p(t) with its derivatives.

    Subclasses set ``keys`` (the ``reference.*`` keys of their kind: name -> (field kind,
    default, description)), build themselves from the scenario's section with
    :meth:`from_section`, and implement :meth:`evaluate`, :attr:`period` and
    :meth:`fourier_coefficients` (the compiled form).
    """

    kind: ClassVar[str] = ""
    keys: ClassVar[dict[str, tuple[str, Any, str]]] = {}

    @classmethod
    @abstractmethod
    def from_section(cls, section: dict[str, Any]) -> Reference:
        """Build from the validated ``[reference]`` table (kind-specific keys only)."""

    @property
    @abstractmethod
    def period(self) -> float:
        """The period T of the path (s)."""

    @abstractmethod
    def evaluate(self, t) -> np.ndarray:
        """Position and its first four derivatives, shape ``(5, 2) + shape(t)``: rows are
        position, velocity, acceleration, jerk, snap; columns x and y."""

    @abstractmethod
    def fourier_coefficients(self) -> tuple[float, np.ndarray, np.ndarray]:
        """``(Omega, centre (2,), coef (K, 4))`` with columns cos_x, sin_x, cos_y, sin_y:
        the compiled kernel evaluates ``c + sum_k coef[k] . (cos, sin) ((k+1) Omega t)``."""

    # -- derived ----------------------------------------------------------------------
    @property
    def omega(self) -> float:
        """Fundamental rate 2 pi / T (rad/s)."""
        return 2.0 * math.pi / self.period

    def position(self, t) -> np.ndarray:
        return self.evaluate(t)[0]

    def centre(self) -> np.ndarray:
        """The centre of the path's Fourier series (the circle's centre)."""
        return np.asarray(self.fourier_coefficients()[1], dtype=float)

    def acceleration_direction(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``beta, beta', beta''`` of the reference acceleration (continuous in t)."""
        t = np.asarray(t, dtype=float)
        d = self.evaluate(t)
        a, j, s = d[2], d[3], d[4]
        a2 = a[0] ** 2 + a[1] ** 2
        db = (a[0] * j[1] - a[1] * j[0]) / a2
        ddb = (a[0] * s[1] - a[1] * s[0]) / a2 - 2.0 * db * (a[0] * j[0] + a[1] * j[1]) / a2
        w, d0 = self.winding()
        raw = np.arctan2(a[1], a[0])
        lin = w * self.omega * t + d0
        beta = lin + _wrap(raw - lin)
        return beta, db, ddb

    def centre_direction(self, t):
        """The direction the gait plan points the mid line at: ``beta(t)``."""
        return self.acceleration_direction(t)[0]

    def winding(self) -> tuple[int, float]:
        """``(w, d0)``: the acceleration turns w times per period, and ``beta - w Omega t``
        stays within pi of d0 (how the compiled kernel makes beta continuous)."""
        cache = getattr(self, "_winding", None)
        if cache is None:
            t = np.linspace(0.0, self.period, 4097)
            a = self.evaluate(t)[2]
            b = np.unwrap(np.arctan2(a[1], a[0]))
            w = int(round((b[-1] - b[0]) / (2.0 * math.pi)))
            dev = b - w * self.omega * t
            d0 = 0.5 * (dev.max() + dev.min())
            d0 = 0.0 if abs(d0) < 1e-12 else float(d0)
            cache = (w, d0)
            object.__setattr__(self, "_winding", cache)
        return cache

    def check_flyable(self) -> None:
        """Refuse a path whose acceleration vanishes somewhere on a period (bad input).

        A path that passed is remembered (references are immutable and the scenario shares
        one per distinct ``[reference]`` table): the check samples 16 384 points, which
        was most of a short run's set-up in sweeps and region verifications."""
        if getattr(self, "_flyable", False):
            return
        n = 16384
        try:
            # the loops use the derivatives up to the snap (R Omega^4 for a circle): a path
            # so fast or so small that they overflow is bad input, not an OverflowError
            with np.errstate(all="ignore"):
                period = float(self.period)
                if not (math.isfinite(period) and period > 0.0):
                    raise OverflowError
                t = np.linspace(0.0, period, n, endpoint=False)
                d = np.asarray(self.evaluate(t), dtype=float)
            if not np.all(np.isfinite(d)):
                raise OverflowError
        except (OverflowError, FloatingPointError, ZeroDivisionError):
            keys = ", ".join(f"{k}={v:g}" for k, v in self.to_dict().items()
                             if isinstance(v, (int, float)) and not isinstance(v, bool))
            raise ConfigError(f"the reference ({keys}) is not finite up to its 4th derivative "
                              "(the loops need its snap): give a slower, larger or longer "
                              "path") from None
        a = d[2]
        mag = np.hypot(a[0], a[1])
        peak = float(mag.max())
        i = int(np.argmin(mag))
        if not np.all(np.isfinite(mag)):
            raise ConfigError("the reference is not finite everywhere on its period")
        if peak == 0.0 or mag[i] < FLYABLE_FRACTION * peak:
            raise ConfigError(
                f"the reference's acceleration vanishes: |a_r| = {mag[i]:.3g} m/s^2 at "
                f"t = {t[i]:.4g} s (peak {peak:.3g}); this vehicle has no gravity or drag, so "
                f"zero acceleration needs zero thrust and B is singular there: give a path "
                f"with |a_r| >= {FLYABLE_FRACTION:g} x its peak everywhere")
        object.__setattr__(self, "_flyable", True)

    def kernel_parameters(self) -> np.ndarray:
        """The vector the compiled kernel reads (layout in :mod:`.kernel`)."""
        from .kernel import pack  # deferred: numba; the reference classes load without it

        cache = getattr(self, "_kernel_parameters", None)
        if cache is None:
            om, c, coef = self.fourier_coefficients()
            w, d0 = self.winding()
            cache = pack(om, c, coef, w, d0)
            cache.flags.writeable = False
            object.__setattr__(self, "_kernel_parameters", cache)
        return cache.copy()  # the caller's to keep

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **{k: getattr(self, k) for k in self.keys}}


def _wrap(x):
    return x - 2.0 * np.pi * np.round(x / (2.0 * np.pi))
