"""tiltalloc: control allocation inside feedback-linearisation loops of a tilt vehicle."""

from .allocators import AllocationProblem, AllocationResult, Allocator, make_allocator, register
from .errors import ConfigError, SimulationError, TiltallocError, UnknownAllocatorError
from .references import CircleReference, FourierReference, Reference
from .scenario import Scenario, load_scenario
from .simulator import ClosedLoop, SimulationResult, simulate
from .status import Status
from .vehicle import Vehicle

__version__ = "0.2.0"

__all__ = ["simulate", "SimulationResult", "ClosedLoop", "load_scenario", "Scenario",
           "Vehicle", "Status", "Reference", "CircleReference", "FourierReference",
           "Allocator", "AllocationProblem", "AllocationResult", "make_allocator", "register",
           "ConfigError", "SimulationError", "TiltallocError", "UnknownAllocatorError",
           "__version__"]
