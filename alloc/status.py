"""Statuses of an allocation and of a run, in increasing gravity.

One enum serves the kernels (as plain integers: numba reads module constants), the result
objects and the files.  Files write the lowercase names (``ok``, ``at_bound``, ...); the
CSV's ``status`` column keeps the integer codes.  A status at or above
:data:`STOPPING` stops a run.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Status", "STOPPING"]


class Status(IntEnum):
    """What happened in one allocation, or how a run ended.

    ========== ==== ==============================================================
    name       code meaning
    ========== ==== ==============================================================
    OK         0    solved as asked
    AT_BOUND   1    solved with an input held at a bound
    FALLBACK   2    the method could not solve it and used its fallback (counted)
    SINGULAR   3    the effectiveness is singular: the run stops
    NONFINITE  4    a non-finite input, state or result: the run stops
    INTERRUPTED 5   the run was interrupted by the user (a run status only)
    DIVERGED   6    the position error grew past the divergence bound
                    (:data:`tiltalloc.alloc.simulator.result.DIVERGED_FACTOR`; a run
                    status only)
    ========== ==== ==============================================================
    """

    OK = 0
    AT_BOUND = 1
    FALLBACK = 2
    SINGULAR = 3
    NONFINITE = 4
    INTERRUPTED = 5
    DIVERGED = 6

    @property
    def label(self) -> str:
        """The lowercase name files and summaries use."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> Status:
        return cls[label.upper()]

    def __str__(self) -> str:
        return self.label

    # A status also equals its label, so ``result.status == "ok"`` reads as it says.
    def __eq__(self, other: object) -> bool:
        if isinstance(other, str):
            return self.label == other
        return int.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        return not self.__eq__(other)

    __hash__ = int.__hash__


STOPPING = Status.SINGULAR
