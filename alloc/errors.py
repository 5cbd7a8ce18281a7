"""Typed exceptions shared by every layer.

Bad input raises :class:`ConfigError` (a ``ValueError``); a numerical failure that stops
a run is reported on the result and raised as :class:`SimulationError` only on request,
so that what was computed before the failure is never lost.
"""

from __future__ import annotations

__all__ = ["TiltallocError", "ConfigError", "UnknownAllocatorError", "SimulationError",
           "OutputError", "shorten"]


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


class OutputError(TiltallocError, OSError):
    """An output file could not be written (e.g. the disk is full); nothing partial is left
    at its path."""


def shorten(value: object, limit: int = 60) -> str:
    """``repr(value)``, cut to about ``limit`` characters for an error message (a value of
    100 kB is not echoed whole)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"
