"""A loop's compiled pieces, found from its code or spec -- for Python callers.

Every loop module has the same compiled functions: ``build`` (the allocation problem),
``derivative`` (the plant), ``record`` (its columns of a row), ``measure``, ``speeds``,
``at_limit`` and ``project``.  The simulator compiles one kernel per loop against them
(:func:`tiltalloc.alloc.simulator.integrator.kernels`); :func:`loop_module` gives Python
callers the same pieces (the driver that calls a Python allocator, the analyses), each
compiled for its loop alone, and the two helpers below call them by loop code.  Nothing
here branches on a loop: a new loop is its module and its :class:`~.base.LoopSpec` (whose
``module`` names it).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from . import realism as RL
from .base import LOOPS, LoopSpec

__all__ = ["spec", "loop_module", "build_problem", "speeds"]


def spec(loop: int | LoopSpec) -> LoopSpec:
    """The registered spec of a loop code (or the spec itself)."""
    if isinstance(loop, LoopSpec):
        return loop
    for s in LOOPS.values():
        if s.code == int(loop):
            return s
    raise ValueError(f"no loop has code {loop!r}; registered: "
                     + ", ".join(f"{s.name} ({s.code})" for s in LOOPS.values()))


_MODULES: dict[int, ModuleType] = {}


def loop_module(loop: int | LoopSpec) -> ModuleType:
    """The module that holds a loop's compiled pieces (:attr:`LoopSpec.module`)."""
    code = loop.code if isinstance(loop, LoopSpec) else int(loop)
    mod = _MODULES.get(code)
    if mod is None:
        mod = _MODULES[code] = importlib.import_module(spec(code).module)
    return mod


def build_problem(loop, t, s, P, RP, ref, B, nu, lo, hi, up, need_pref) -> int:
    """Fill the allocation problem at (t, s); return the number of inputs.  No fault has
    happened (the loop module's ``build`` takes the realism state)."""
    return loop_module(loop).build(t, s, P, RL.NO_FAULT, RP, ref, B, nu, lo, hi, up,
                                   need_pref)


def speeds(loop, s, u, P):
    """The propeller speeds (for the time at a limit and the smallest omega)."""
    return loop_module(loop).speeds(s, u, P)
