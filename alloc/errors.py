"""Typed exceptions shared by every layer.

Bad input raises :class:`ConfigError` (a ``ValueError``); a numerical failure that stops
a run is reported on the result and raised as :class:`SimulationError` only on request,
so that what was computed before the failure is never lost.
"""

from __future__ import annotations

__all__ = ["TiltallocError", "ConfigError", "UnknownAllocatorError", "SimulationError"]


class TiltallocError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(TiltallocError, ValueError):
    """Bad input: an unknown name, a value of the wrong type or out of range."""


class UnknownAllocatorError(ConfigError):
    """An allocator name that is not registered (or whose backend is not installed)."""


class SimulationError(TiltallocError, RuntimeError):
    """A run stopped on a numerical failure; ``.result`` keeps what was computed."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result
