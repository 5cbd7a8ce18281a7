"""The simulator: the compiled ode3 loop (:mod:`.integrator`, one kernel per loop), the
result object (:mod:`.result`), the driver (:mod:`.driver`: :func:`simulate`,
:class:`ClosedLoop`) and the kernels' warm-up (:mod:`.warm`: :func:`warm_kernels`)."""

from .driver import MAX_AUTO_ROWS, ClosedLoop, simulate
from .integrator import COMMON_COLUMNS
from .result import SimulationResult
from .warm import WarmUp, warm_kernels, warm_runs

__all__ = ["simulate", "SimulationResult", "ClosedLoop", "COMMON_COLUMNS", "MAX_AUTO_ROWS",
           "columns_for", "warm_kernels", "warm_runs", "WarmUp"]


def columns_for(loop) -> tuple[str, ...]:
    """The CSV columns of a loop's runs."""
    return loop.columns(COMMON_COLUMNS)
