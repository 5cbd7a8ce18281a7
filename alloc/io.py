"""Output files: the path check every command runs before any work, and strict JSON.

Every writer of the toolkit goes through here, so that one rule holds for all of them.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = ["check_output_path", "json_safe"]


def check_output_path(path: str | os.PathLike) -> None:
    """Raise :class:`ConfigError` when ``path`` cannot be written, before any run.

    A new path in an existing, writable directory or an existing regular file that may be
    written is accepted; a directory is not.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ConfigError(f"cannot write {path}: it is a directory; give a file name")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise ConfigError(f"cannot write {path}: directory {d} does not exist")
    if not os.access(d, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ConfigError(f"cannot write {path}: permission denied")


def json_safe(x: Any) -> Any:
    """Plain JSON types throughout, for every JSON writer of the toolkit.

    Infinite values become the strings ``"inf"``/``"-inf"`` (a limit that is not set) and NaN
    becomes ``None``: JSON has neither.  Enums (statuses) become their lowercase names.
    """
    from enum import Enum

    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return [json_safe(v) for v in x.tolist()]
    if isinstance(x, Enum):
        return x.name.lower()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x
