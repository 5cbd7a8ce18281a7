"""Problem generators: random and degenerate allocation problems of a loop's shape, random
initial states around a scenario's, and a loop's scenario on the ellipse."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from tiltalloc.alloc import Scenario, load_scenario
from tiltalloc.alloc.allocators import AllocationProblem
from tiltalloc.alloc.loops import get_loop

from .thresholds import (
    CIRCLE_SCENARIOS,
    DEGENERATE_CASES,
    ELLIPSE,
    N_RANDOM_PROBLEMS,
    START_POSITION,
    START_VELOCITY,
    STARTS,
)

__all__ = ["random_problems", "degenerate_problems", "random_starts", "ellipse_scenario"]


def _problem(B, nu, lo, hi, up):
    return AllocationProblem(np.asarray(B, dtype=float), np.asarray(nu, dtype=float),
                             np.asarray(lo, dtype=float), np.asarray(hi, dtype=float),
                             np.asarray(up, dtype=float))


def _thrust_inputs(loop: str) -> bool:
    """Whether ``loop``'s inputs are the squared speeds (the scheduled loop: q >= 0)."""
    return get_loop(loop).tilt_scheduled


def _shape(loop: str, shape: tuple[int, int] | None = None
           ) -> tuple[int, np.ndarray, float]:
    """Inputs, typical column scale of B and of nu in ``loop``'s problems (or in an m x n
    ``shape``: unit columns, nu ~ 3)."""
    if shape is not None:
        return shape[1], np.ones(shape[1]), 3.0
    if _thrust_inputs(loop):  # a = (1/m) R J q: entries ~ k_f/m, nu ~ the acceleration
        return 2, np.array([1e-3, 1e-3]), 10.0
    # FL3/FL4: speed columns 2 omega k_f/m ~ 0.3, the tilt column ~ |a| ~ 10
    return 3, np.array([0.3, 0.3, 10.0]), 30.0


def random_problems(loop: str = "fl3", count: int = N_RANDOM_PROBLEMS, seed: int = 0,
                    bounded: bool = True, shape: tuple[int, int] | None = None) -> list:
    """Random well-conditioned problems of ``loop``'s shape (2 x 3, or 2 x 2 for gait), or
    of an m x n ``shape`` (e.g. one of :data:`GENERAL_SHAPES`; ``loop`` is then unused).

    ``B`` has the loop's column scales and a condition number of ``B B^T`` below 1e6;
    with ``bounded`` each input gets a box (some sides infinite) that holds ``u_pref``,
    chosen so that bounds are often active; else the box is the whole line.
    """
    n, cs, ns = _shape(loop, shape)
    m = 2 if shape is None else shape[0]
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        B = rng.standard_normal((m, n)) * cs
        if np.linalg.cond(B @ B.T) > 1e6:
            continue
        nu = rng.standard_normal(m) * ns
        u0 = np.linalg.lstsq(B, nu, rcond=None)[0]  # where an unbounded method would go
        if bounded:
            width = np.abs(u0) + 1e-3
            thrusts = shape is None and _thrust_inputs(loop)
            if thrusts:
                lo = rng.uniform(0.0, 1.0, n) * width
            else:
                lo = -rng.uniform(0.0, 1.5, n) * width
            hi = lo + rng.uniform(0.2, 2.0, n) * width
            open_ = rng.random((2, n)) < 0.2
            lo = np.where(open_[0] & (not thrusts), -np.inf, lo)
            hi = np.where(open_[1], np.inf, hi)
            # u_pref inside the box (an infinite side replaced by a finite stand-in)
            a = np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi, u0) - width)
            b = np.where(np.isfinite(hi), hi, a + 2 * width)
            up = a + rng.random(n) * (b - a)
        else:
            lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
            up = rng.standard_normal(n) * np.abs(u0)
        out.append(_problem(B, nu, lo, hi, up))
    return out


def degenerate_problems(loop: str, case: str, shape: tuple[int, int] | None = None) -> list:
    """The degenerate problems of one case (see :data:`DEGENERATE_CASES`) in ``loop``'s shape
    (or in an m x n ``shape``).

    ``singular-B``: a rank-one and a zero ``B``, with ``nu`` in and off its range, bounded
    and not; ``nonfinite-nu``: NaN or infinite ``nu``; ``nonfinite-B``: a NaN or infinite
    entry of ``B``; ``empty-box``: ``lo > hi`` on one input.
    """
    n, cs, ns = _shape(loop, shape)
    m = 2 if shape is None else shape[0]
    inf = np.inf
    if shape is None:
        a = np.array([1.0, 2.0])
        b = np.array([1.0, -0.5, 0.25])[:n] * cs
        good = np.array([[1.0, 0.3, -0.4], [0.2, 1.0, 0.5]])[:, :n] * cs
        off = np.array([1.0, -1.0])
    else:
        a = np.arange(1.0, m + 1.0)
        b = np.cos(np.arange(n))
        good = np.eye(m, n) + 0.3 * np.sin(np.add.outer(np.arange(m), 2 * np.arange(n)))
        off = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)  # not along a: off the range
    thrusts = shape is None and _thrust_inputs(loop)
    box = (np.zeros(n), np.full(n, 1e4)) if thrusts else (np.full(n, -50.0), np.full(n, 50.0))
    free = (np.zeros(n), np.full(n, inf)) if thrusts else (np.full(n, -inf), np.full(n, inf))
    up = np.full(n, 100.0) if thrusts else np.zeros(n)
    cases: dict[str, list] = {"singular-B": [], "nonfinite-nu": [], "nonfinite-B": [],
                              "empty-box": []}
    for B in (np.outer(a, b), np.zeros((m, n))):
        for nu in (ns * a / np.linalg.norm(a), ns * off):
            for lo, hi in (box, free):
                cases["singular-B"].append(_problem(B, nu, lo, hi, up))
    for bad in ([np.nan, 1.0], [inf, 1.0], [1.0, -inf], [np.nan, np.nan]):
        nu = np.ones(m)
        nu[:min(2, m)] = bad[:min(2, m)]
        cases["nonfinite-nu"].append(_problem(good, nu, *box, up))
    first = np.zeros(m)
    first[0] = ns
    for val in (np.nan, inf):
        for idx in ((0, 0), (m - 1, n - 1)):
            B = good.copy()
            B[idx] = val
            cases["nonfinite-B"].append(_problem(B, first, *box, up))
    lo, hi = box[0].copy(), box[1].copy()
    lo[0], hi[0] = 10.0, 5.0
    cases["empty-box"].append(_problem(good, ns * off, lo, hi, np.clip(up, lo, hi)))
    try:
        return cases[case]
    except KeyError:
        raise ValueError(f"unknown case {case!r}; accepted: {', '.join(DEGENERATE_CASES)}"
                         ) from None


def random_starts(scenario, count: int = STARTS, seed: int = 0,
                  position: float = START_POSITION, velocity: float = START_VELOCITY
                  ) -> list[dict[str, Any]]:
    """Initial-state overrides drawn uniformly in the discs ``|dp| <= position`` and
    ``|dv| <= velocity`` around the scenario's initial position and velocity."""
    sc = load_scenario(scenario)
    p0 = np.asarray(sc.get("initial.position"), dtype=float)
    v0 = np.asarray(sc.get("initial.velocity"), dtype=float)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        a, b = rng.uniform(0.0, 2 * np.pi, 2)
        rp, rv = position * math.sqrt(rng.random()), velocity * math.sqrt(rng.random())
        out.append({"initial.position": [float(p0[0] + rp * math.cos(a)),
                                         float(p0[1] + rp * math.sin(a))],
                    "initial.velocity": [float(v0[0] + rv * math.cos(b)),
                                         float(v0[1] + rv * math.sin(b))]})
    return out


def ellipse_scenario(loop: str):
    """``loop``'s built-in scenario flying the reference of the built-in ``ellipse``."""
    ell = load_scenario(ELLIPSE)
    if ell.loop.name == loop:
        return ell
    ref = {k: v for k, v in ell.flat().items() if k.startswith("reference.")}
    sc = load_scenario(CIRCLE_SCENARIOS[loop]).with_overrides(ref)
    data = copy.deepcopy(sc.data)
    data["name"] = f"{ELLIPSE}-{loop}"
    return Scenario(data, sc.overrides)
