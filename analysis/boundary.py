"""Where a stability verdict changes along one parameter: a grid scan, then bisection.

Shared by the rotating-frame boundaries (:mod:`.sampled`) and the orbit's
(:mod:`.floquet_margins`): both scan a grid first, so a window of stability beyond a first
loss (or below a first gain) is not skipped silently, then bisect in log between the two
grid points that bracket the change.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["first_loss", "lowest_stable"]


def _bisect(stable: Callable[[float], bool], good: float, bad: float, rel: float) -> float:
    """The last stable value between ``good`` (stable) and ``bad`` (not), to ``rel``."""
    while abs(bad / good - 1) > rel:
        mid = math.sqrt(good * bad)
        if stable(mid):
            good = mid
        else:
            bad = mid
    return good


def first_loss(stable: Callable[[float], bool], grid: Sequence[float], rel: float) -> float:
    """The largest stable value before the first grid point where ``stable`` turns false
    (scanned upwards, then bisected in log to ``rel``); inf when it never does, 0 when it
    is false at the grid's start."""
    if not stable(float(grid[0])):
        return 0.0
    prev = float(grid[0])
    for v in grid[1:]:
        if not stable(float(v)):
            return _bisect(stable, prev, float(v), rel)
        prev = float(v)
    return math.inf


def lowest_stable(stable: Callable[[float], bool], grid: Sequence[float], rel: float
                  ) -> float:
    """The lowest value above the highest unstable grid point with ``stable`` true (the
    whole grid scanned, then bisected in log to ``rel``): inf when the grid's top is
    unstable, the grid's start when all of it is stable."""
    ok = np.array([stable(float(f)) for f in grid])
    if not ok[-1]:
        return math.inf
    bad = np.nonzero(~ok)[0]
    if len(bad) == 0:
        return float(grid[0])
    a, b = float(grid[bad[-1]]), float(grid[bad[-1] + 1])
    while b / a > 1 + rel:
        mid = math.sqrt(a * b)
        if stable(mid):
            b = mid
        else:
            a = mid
    return b
