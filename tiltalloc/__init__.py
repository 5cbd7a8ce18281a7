"""tiltalloc: control allocation inside feedback-linearisation loops of a tilt vehicle.

The layers, bottom to top (each imports only those below it):

- :mod:`tiltalloc.alloc` -- vehicle, references, loop specs, allocators, simulator, scenarios;
- :mod:`tiltalloc.analysis` -- metrics, comparison, linear/saturation/drift analysis;
- :mod:`tiltalloc.reports` -- figures and the typeset report;
- this package -- the command line and the public API below.

The public names are imported on first use, so ``import tiltalloc`` stays cheap::

    import tiltalloc
    res = tiltalloc.simulate("fl3", "nullspace", duration=100.0)
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__

# public name -> module that defines it
_API = {
    "simulate": "tiltalloc.alloc.simulator",
    "SimulationResult": "tiltalloc.alloc.simulator",
    "ClosedLoop": "tiltalloc.alloc.simulator",
    "load_scenario": "tiltalloc.alloc.scenario",
    "Scenario": "tiltalloc.alloc.scenario",
    "Allocator": "tiltalloc.alloc.allocators",
    "AllocationProblem": "tiltalloc.alloc.allocators",
    "AllocationResult": "tiltalloc.alloc.allocators",
    "allocate": "tiltalloc.alloc.allocators.api",
    "allocate_many": "tiltalloc.alloc.allocators.api",
    "AllocationBatch": "tiltalloc.alloc.allocators.api",
    "register": "tiltalloc.alloc.allocators",
    "unregister": "tiltalloc.alloc.allocators",
    "make_allocator": "tiltalloc.alloc.allocators",
    "available_allocators": "tiltalloc.alloc.allocators",
    "Status": "tiltalloc.alloc.status",
    "Vehicle": "tiltalloc.alloc.vehicle",
    "ConfigError": "tiltalloc.alloc.errors",
    "SimulationError": "tiltalloc.alloc.errors",
    "TiltallocError": "tiltalloc.alloc.errors",
    "UnknownAllocatorError": "tiltalloc.alloc.errors",
    "compare": "tiltalloc.analysis.compare",
    "sweep": "tiltalloc.analysis.sweep",
    "analyze": "tiltalloc.analysis.cli",
    "invertibility_map": "tiltalloc.analysis.invertibility",
    "advise": "tiltalloc.analysis.advise",
    "Advice": "tiltalloc.analysis.advise",
    "report": "tiltalloc.reports.report",
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name: str) -> Any:
    mod = _API.get(name)
    if mod is None:
        raise AttributeError(f"module 'tiltalloc' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
