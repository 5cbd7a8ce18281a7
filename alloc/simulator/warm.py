"""Load the compiled kernels a set of scenarios needs, compiling the missing ones in parallel.

Every loop has its own kernel (:func:`.integrator.kernels`), and numba compiles each in
seconds (5-9 s on the reference machine), one at a time per process.  A job that runs
several loops -- the report, a comparison -- would compile them one after the other at its
first runs.  :func:`warm_kernels` compiles the kernels that are not in numba's on-disk cache
yet in forked processes of the engine (:mod:`tiltalloc.alloc.engine`, ``"processes"``), up
to ``processes`` at once, then loads them all here, so that processes forked afterwards
inherit them.  With everything cached it only loads.  An interrupt ends the compiling
processes at once (the engine's interrupt policy); what they cached is whole or absent
(numba writes its cache files atomically).

A warm-up that fails is harmless: the run that needs the kernel compiles it again and
reports its own error.
"""

from __future__ import annotations

import importlib
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .. import engine as E
from ..allocators import kernel as K
from ..loops import dispatch as D
from . import integrator as I
from .driver import ClosedLoop, simulate

__all__ = ["warm_kernels", "warm_runs", "WarmUp"]

# rough compile seconds of a unit, to share them out (longest first); the 3-D loop's run
# (its stage and the general solver) takes the longest
_COST = {"run": 6.0, "closed": 2.0, "own": 40.0}


def _cost(unit: tuple[str, Any]) -> float:
    return _COST["own" if unit[1].loop.runner else unit[0]]


@dataclass
class WarmUp:
    """What :func:`warm_kernels` did: the units it compiled (``cold``), the processes it
    used, and its wall time."""

    cold: list[str] = field(default_factory=list)
    processes: int = 1
    seconds: float = 0.0


def _dispatchers(kind: str, scenario: Any) -> list[Any]:
    runner = scenario.loop.runner
    if runner:  # a loop family with a simulator of its own names its compiled functions
        return importlib.import_module(runner).dispatchers() if kind == "run" else []
    if kind == "run":
        return [I.kernels(scenario.loop).run]
    L = D.loop_module(scenario.loop)
    return [L.build, L.derivative, K.allocate]


def _cached(dispatcher: Any) -> bool:
    """Whether numba's cache holds an index for this dispatcher (its entries are checked
    when it loads; a stale one only makes the warm-up serial)."""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:  # no cache (in-memory fallback) or another numba: assume cold
        return False


def _do(kind: str, scenario: Any) -> None:
    try:
        if kind == "run":
            simulate(scenario, "pinv", duration=2.0 * float(scenario.get("sim.dt")))
        else:
            cl = ClosedLoop(scenario, "qp")
            s0 = scenario.initial_state()
            u, _ = cl.control(0.0, s0)
            cl.derivative(0.0, s0, u)
    except Exception:  # noqa: BLE001 - see the module docstring
        pass


def _child(units: Sequence[tuple[str, Any]]) -> None:
    for kind, sc in units:
        _do(kind, sc)


def warm_kernels(scenarios: Iterable[Any], *, closed_loop: bool = True,
                 processes: int | None = None) -> WarmUp:
    """Load the kernels the runs of ``scenarios`` need (and, with ``closed_loop``, the
    pieces :class:`.ClosedLoop` steps from Python: the problem, the plant, the allocator),
    compiling those numba has not cached in up to ``processes`` processes at once (default:
    the CPU count).  One scenario per loop is enough; the rest are skipped."""
    t0 = time.perf_counter()
    seen: dict[str, Any] = {}
    for sc in scenarios:
        seen.setdefault(sc.loop.name, sc)
    kinds = ("run", "closed") if closed_loop else ("run",)
    # a loop with its own simulator has no Python-stepped closed loop to warm
    units = [(k, sc) for k in kinds for sc in seen.values()
             if k == "run" or not sc.loop.runner]
    cold = [u for u in units if not all(_cached(d) for d in _dispatchers(*u))]
    info = WarmUp([f"{k} {sc.loop.name}" for k, sc in cold])
    limit = processes or E.default_workers()
    if limit > 1 and len(cold) > 1 and E.forks():
        first = next((u for u in cold if u[0] == "closed"), None)
        if first is not None:
            # every closed-loop unit needs the allocator: compiled here first, not in each
            _do(*first)
            cold.remove(first)
        n = info.processes = max(1, min(limit, len(cold)))
        # longest first, each to the least loaded process (process 0 is this one)
        share: list[list[tuple[str, Any]]] = [[] for _ in range(n)]
        load = [0.0] * n
        for u in sorted(cold, key=lambda u: -_cost(u)):
            i = load.index(min(load))
            share[i].append(u)
            load[i] += _cost(u)
        rest = [s for s in share[1:] if s]
        with E.Engine(E.PROCESSES, workers=len(rest)) as eng:
            futures = [eng.submit(_child, s) for s in rest]
            _child(share[0])
            eng.gather(futures)
    for u in units:  # load what the children compiled (and anything still missing)
        _do(*u)
    info.seconds = time.perf_counter() - t0
    return info


def warm_runs(runs: Iterable[tuple[Any, str]], *, closed_loop: bool = False,
              processes: int | None = None) -> WarmUp:
    """:func:`warm_kernels` for the scenarios of ``runs`` ((scenario, allocator) pairs),
    then one step of each distinct loop and allocator: what a method imports on its first
    call (a library backend, a Python allocator's module) is imported here too, before
    the caller's workers start."""
    runs = list(runs)
    info = warm_kernels([sc for sc, _ in runs], closed_loop=closed_loop, processes=processes)
    seen: set[tuple[str, str]] = set()
    for sc, name in runs:
        if (sc.loop.name, name) in seen:
            continue
        seen.add((sc.loop.name, name))
        try:
            simulate(sc, name, duration=float(sc.get("sim.dt")))
        except Exception:  # noqa: BLE001 - the run itself will report it
            pass
    return info
