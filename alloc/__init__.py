"""tiltalloc: control allocation inside feedback-linearisation loops of a tilt vehicle.

The public names are imported on first use (a module ``__getattr__``), so that importing a
submodule such as ``tiltalloc.alloc.errors`` does not load the simulator and its compiled
kernels.
"""

from __future__ import annotations

import importlib
from typing import Any

from tiltalloc._version import __version__

from .errors import ConfigError, SimulationError, TiltallocError, UnknownAllocatorError

# public name -> submodule that defines it
_LAZY = {
    "simulate": "simulator",
    "SimulationResult": "simulator",
    "ClosedLoop": "simulator",
    "load_scenario": "scenario",
    "Scenario": "scenario",
    "Vehicle": "vehicle",
    "Status": "status",
    "Reference": "references",
    "CircleReference": "references",
    "FourierReference": "references",
    "Allocator": "allocators",
    "AllocationProblem": "allocators",
    "AllocationResult": "allocators",
    "make_allocator": "allocators",
    "register": "allocators",
    "unregister": "allocators",
}

__all__ = ["simulate", "SimulationResult", "ClosedLoop", "load_scenario", "Scenario",
           "Vehicle", "Status", "Reference", "CircleReference", "FourierReference",
           "Allocator", "AllocationProblem", "AllocationResult", "make_allocator", "register",
           "unregister", "ConfigError", "SimulationError", "TiltallocError",
           "UnknownAllocatorError", "__version__"]


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(__all__) | set(globals()))
