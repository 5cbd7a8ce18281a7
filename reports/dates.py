"""The report's date: ``SOURCE_DATE_EPOCH`` (reproducible builds) or now.

A light module of its own, so that ``tiltalloc report`` checks the variable before it
imports the report (whose imports reach numpy.f2py, which dies on a bad value at import).
"""

from __future__ import annotations

import datetime as _dt
import os

from tiltalloc.alloc.errors import ConfigError

__all__ = ["source_date"]


def source_date() -> tuple[_dt.datetime, bool]:
    """The report's date and whether it came from ``SOURCE_DATE_EPOCH``."""
    sde = os.environ.get("SOURCE_DATE_EPOCH")
    if sde:
        try:
            return _dt.datetime.fromtimestamp(int(sde), _dt.UTC), True
        except (ValueError, OverflowError, OSError):
            raise ConfigError(f"SOURCE_DATE_EPOCH={sde!r} is not a Unix time in seconds"
                              ) from None
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0), False
