"""A loop's compiled pieces, found from its code or spec -- for Python callers.

Every loop module has the same compiled functions: ``build`` (the allocation problem),
``derivative`` (the plant), ``record`` (its columns of a row), ``measure``, ``speeds``,
``at_limit`` and ``project``.  The simulator compiles one kernel per loop against them
(:func:`tiltalloc.alloc.simulator.integrator.kernels`); the functions here call the same
pieces one at a time from Python (the analyses, the driver that calls a Python allocator,
the tests), each compiled for its loop alone.  Nothing here branches on a loop: a new loop
is its module and its :class:`~.base.LoopSpec` (whose ``module`` names it).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from . import realism as RL
from .base import LOOPS, LoopSpec

__all__ = ["spec", "loop_module", "build_problem", "plant", "build_problem_x", "plant_x",
           "record_loop", "measure", "speeds", "at_limit", "project"]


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
    happened (see :func:`build_problem_x` for the loop with its realism state)."""
    return loop_module(loop).build(t, s, P, RL.NO_FAULT, RP, ref, B, nu, lo, hi, up,
                                   need_pref)


def plant(loop, t, s, u, P, RP, ref, ds) -> None:
    """State derivative of the plant under the inputs u, no fault having happened."""
    loop_module(loop).derivative(t, s, u, P, RL.NO_FAULT, RP, ref, ds)


def build_problem_x(loop, t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref) -> int:
    """Fill the allocation problem at (t, s) (s as the controller measures it); return the
    number of inputs.  X is the realism state (:func:`.realism.new_state`)."""
    return loop_module(loop).build(t, s, P, X, RP, ref, B, nu, lo, hi, up, need_pref)


def plant_x(loop, t, s, u, P, X, RP, ref, ds) -> None:
    """State derivative of the plant under the inputs u (design section 4), with the
    realism state X."""
    loop_module(loop).derivative(t, s, u, P, X, RP, ref, ds)


def record_loop(loop, t, s, u, P, X, RP, ref, row):
    """The loop's columns of a row; returns the q the propellers realise (for the split)."""
    return loop_module(loop).record(t, s, u, P, X, RP, ref, row)


def measure(loop, s, X, P, m) -> None:
    """The state as the controller measures it (realised speeds, noise) into m."""
    loop_module(loop).measure(s, X, P, m)


def speeds(loop, s, u, P):
    """The propeller speeds (for the time at a limit and the smallest omega)."""
    return loop_module(loop).speeds(s, u, P)


def at_limit(loop, s, u, P) -> bool:
    return loop_module(loop).at_limit(s, u, P)


def project(loop, s, P) -> None:
    loop_module(loop).project(s, P)
