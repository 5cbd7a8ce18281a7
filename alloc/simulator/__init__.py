"""The simulator: the compiled ode3 loop (:mod:`.integrator`), the result object
(:mod:`.result`) and the driver (:mod:`.driver`: :func:`simulate`, :class:`ClosedLoop`)."""

from .driver import MAX_AUTO_ROWS, ClosedLoop, simulate
from .integrator import COMMON_COLUMNS
from .result import SimulationResult

__all__ = ["simulate", "SimulationResult", "ClosedLoop", "COMMON_COLUMNS", "MAX_AUTO_ROWS",
           "columns_for"]


def columns_for(loop) -> tuple[str, ...]:
    """The CSV columns of a loop's runs."""
    return loop.columns(COMMON_COLUMNS)
