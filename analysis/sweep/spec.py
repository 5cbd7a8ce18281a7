"""The sweep spec: a TOML file (or text, or dict) read and checked into a :class:`SweepSpec`.

The format is in :mod:`tiltalloc.analysis.sweep`.  Every value is checked against its
scenario key's type and range here, before any run.
"""

from __future__ import annotations

import difflib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltalloc.alloc.errors import ConfigError, shorten
from tiltalloc.alloc.io import parse_toml, read_input
from tiltalloc.alloc.scenario import SCENARIO_KEYS, load_scenario, loop_keys
from tiltalloc.alloc.simulator.driver import _check_size, check_size
from tiltalloc.alloc.tilt3d.geometry import geometry_from_section
from tiltalloc.alloc.tilt3d.loop import n_columns

from ..compare import check_allocators

__all__ = ["SweepSpec", "GridAxis", "RandomAxis", "load_spec", "SPEC_KEYS", "MAX_RUNS",
           "MAX_AXIS_VALUES"]

#: ceilings of a spec, checked before anything is expanded: runs in one sweep (its index
#: mask and row count; 1e7 runs of 0.1 s are 12 core-days) ...
MAX_RUNS = 10**7
#: ... and values of one grid axis (each is validated as a scenario value, ~70 us apiece:
#: 3e6 values took 200 s before the first run)
MAX_AXIS_VALUES = 10**4

#: the spec's top-level keys
SPEC_KEYS = ("scenario", "allocators", "duration", "seed", "samples", "set", "grid", "random")
_DISTRIBUTIONS = ("uniform", "normal", "choice")


def _err(msg: str) -> ConfigError:
    return ConfigError(msg)


@dataclass(frozen=True)
class GridAxis:
    """A grid axis: ``key`` takes each of ``values`` (already parsed)."""

    key: str
    values: tuple


@dataclass(frozen=True)
class RandomAxis:
    """A random axis: ``dist`` in uniform/normal/choice with ``params``; ``offset`` adds the
    draw to the scenario's value instead of replacing it.  For uniform/normal ``params`` is
    one (a, b) pair per component (scalar keys: one pair)."""

    key: str
    dist: str
    params: tuple
    offset: bool = False


@dataclass
class SweepSpec:
    """A validated sweep spec (see the module docstring for the format)."""

    scenario: Any                    # name or path as given
    allocators: tuple[str, ...]
    duration: float
    seed: int
    samples: int
    sets: dict[str, Any]
    grid: tuple[GridAxis, ...]
    random: tuple[RandomAxis, ...]
    base: dict[str, Any] = field(repr=False, default_factory=dict)   # scenario data + sets
    text: str = field(repr=False, default="")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.grid)

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * max(1, self.samples)

    @property
    def n_runs(self) -> int:
        return self.n_points * len(self.allocators)

    def to_dict(self) -> dict[str, Any]:
        """The expanded spec (what ``_sweep.json`` holds and ``resume`` compares)."""
        return {"scenario": str(self.scenario), "allocators": list(self.allocators),
                "duration": self.duration, "seed": self.seed, "samples": self.samples,
                "set": self.sets,
                "grid": {a.key: list(a.values) for a in self.grid},
                "random": {a.key: {a.dist: [list(p) if isinstance(p, tuple) else p
                                            for p in a.params], "offset": a.offset}
                           for a in self.random},
                "n_runs": self.n_runs, "base": self.base}


def _field(key: str, base=None):
    """The key's field in the scenario's table (the planar one, or its loop family's)."""
    keys = SCENARIO_KEYS if base is None else loop_keys(base.loop)
    f = keys.get(key)
    if f is None:
        close = difflib.get_close_matches(key, keys, n=1)
        raise _err(f"unknown key {key!r}{' (did you mean ' + close[0] + '?)' if close else ''}"
                   f"; accepted: {', '.join(keys)}")
    return f


def _components(base, key: str) -> int:
    """Number of components of ``key`` (0 for a scalar)."""
    f = _field(key, base)
    return len(base.get(key)) if f.kind == "floats" else 0


def _number(where: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise _err(f"{where}: {x!r} is not a finite number")
    return float(x)


def _grid_axis(base, key: str, raw: Any) -> GridAxis:
    f = _field(key, base)
    if isinstance(raw, dict):
        extra = set(raw) - {"start", "stop", "num"}
        if extra or set(raw) != {"start", "stop", "num"}:
            raise _err(f"grid axis {key!r}: expected a list or {{ start, stop, num }}, got "
                       f"keys {', '.join(sorted(raw)) or 'none'}")
        if f.kind not in ("float", "int"):
            raise _err(f"grid axis {key!r}: start/stop/num needs a numeric scalar key")
        a, b = _number(f"grid axis {key!r} start", raw["start"]), _number(
            f"grid axis {key!r} stop", raw["stop"])
        num = raw["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise _err(f"grid axis {key!r}: num = {num!r} must be an integer >= 1")
        if num > MAX_AXIS_VALUES:
            raise _err(f"grid axis {key!r}: num = {num} exceeds the ceiling of "
                       f"{MAX_AXIS_VALUES} values per axis; use fewer values or samples "
                       "of a random axis")
        values = [float(v) for v in np.linspace(a, b, num)]
        if f.kind == "int":
            values = [int(round(v)) for v in values]
    elif isinstance(raw, list):
        values = list(raw)
        if len(values) > MAX_AXIS_VALUES:
            raise _err(f"grid axis {key!r}: {len(values)} values exceed the ceiling of "
                       f"{MAX_AXIS_VALUES} per axis")
    else:
        raise _err(f"grid axis {key!r}: expected a list of values or {{ start, stop, num }}, "
                   f"got {raw!r}")
    if not values:
        raise _err(f"grid axis {key!r} has no values; give a non-empty list or "
                   "{ start, stop, num } with num >= 1")
    parsed = []
    for v in values:  # each value checked against the key's type and range
        sc = base.with_overrides({key: v})
        parsed.append(sc.get(key))
    return GridAxis(key, tuple(tuple(v) if isinstance(v, list) else v for v in parsed))


def _random_axis(base, key: str, raw: Any) -> RandomAxis:
    f = _field(key, base)
    if not isinstance(raw, dict):
        raise _err(f"random axis {key!r}: expected {{ uniform = [lo, hi] }}, "
                   f"{{ normal = [mean, std] }} or {{ choice = [...] }}, got {raw!r}")
    dists = [d for d in _DISTRIBUTIONS if d in raw]
    extra = set(raw) - set(_DISTRIBUTIONS) - {"offset"}
    if len(dists) != 1 or extra:
        raise _err(f"random axis {key!r}: give exactly one of uniform, normal, choice (and "
                   f"optionally offset = true); got {', '.join(sorted(raw)) or 'nothing'}")
    dist = dists[0]
    offset = raw.get("offset", False)
    if not isinstance(offset, bool):
        raise _err(f"random axis {key!r}: offset = {offset!r} must be true or false")
    p = raw[dist]
    n = _components(base, key)
    if dist == "choice":
        if offset:
            raise _err(f"random axis {key!r}: offset applies to uniform and normal only")
        if not isinstance(p, list) or not p:
            raise _err(f"random axis {key!r}: choice needs a non-empty list of values")
        params = tuple(GridAxis(key, _grid_axis(base, key, p).values).values)
        return RandomAxis(key, dist, params, False)
    if f.kind not in ("float", "floats"):
        raise _err(f"random axis {key!r}: {dist} needs a numeric key (this one takes "
                   f"{f.describe()}); use choice")
    what = "[lo, hi] with lo <= hi" if dist == "uniform" else "[mean, std] with std >= 0"

    def pair(q) -> tuple[float, float]:
        if not isinstance(q, list) or len(q) != 2:
            raise _err(f"random axis {key!r}: {dist} = {p!r} is not valid: expected {what}"
                       + (f", or {n} such pairs" if n else ""))
        a, b = (_number(f"random axis {key!r} {dist}", x) for x in q)
        if (dist == "uniform" and not a <= b) or (dist == "normal" and b < 0):
            raise _err(f"random axis {key!r}: {dist} = {p!r} is not valid: expected {what}")
        return a, b

    if n and isinstance(p, list) and p and all(isinstance(q, list) for q in p):
        if len(p) != n:
            raise _err(f"random axis {key!r}: {dist} has {len(p)} pairs, the key has {n} "
                       "components")
        params = tuple(pair(q) for q in p)
    else:
        params = (pair(p),) * max(1, n)
    axis = RandomAxis(key, dist, params, offset)
    if dist == "uniform":  # both ends of the box must be valid values of the key
        for end in (0, 1):
            base.with_overrides({key: _apply(base, axis, [q[end] for q in params])})
    return axis


def _apply(base, axis: RandomAxis, draw: list[float]) -> Any:
    """The key's value for a draw (one number per component)."""
    if axis.offset:
        cur = base.get(axis.key)
        if isinstance(cur, list):
            return [float(c) + d for c, d in zip(cur, draw, strict=True)]
        return float(cur) + draw[0]
    return list(draw) if isinstance(base.get(axis.key), list) else draw[0]


def load_spec(spec: str | os.PathLike | dict | SweepSpec) -> SweepSpec:
    """Read and validate a sweep spec: a TOML path, TOML text or a dict.

    Raises
    ------
    tiltalloc.alloc.errors.ConfigError
        With one line naming the problem: an unknown key, an axis with no values, a
        distribution with wrong parameters, random axes with ``samples = 0`` ...
    """
    if isinstance(spec, SweepSpec):
        return spec
    if not isinstance(spec, (str, os.PathLike, dict)):
        raise TypeError(f"spec = {shorten(spec)}: expected a path, TOML text, a dict or a "
                        "SweepSpec")
    text = ""
    spec_dir = None
    if isinstance(spec, dict):
        raw = spec
    else:
        s = os.fspath(spec)
        if isinstance(s, bytes):
            s = os.fsdecode(s)
        p = Path(s)
        # a path: one line naming an existing entry or a .toml file; TOML text otherwise
        # (``we=ird.toml`` is a file name, not the assignment it looks like)
        if "\n" not in s and (s.endswith(".toml") or os.path.lexists(s)
                               or "=" not in s or isinstance(spec, os.PathLike)):
            raw_bytes = read_input(p, "the sweep spec")
            spec_dir = p.resolve().parent
            raw = parse_toml(raw_bytes, f"the sweep spec {s}")
            text = raw_bytes.decode("utf-8")
        else:
            text = s
            raw = parse_toml(s.encode("utf-8", "surrogateescape"), "the sweep spec")
    unknown = [k for k in raw if k not in SPEC_KEYS]
    if unknown:
        raise _err(f"unknown key {unknown[0]!r} in the sweep spec; accepted: "
                   + ", ".join(SPEC_KEYS))
    if "scenario" not in raw:
        raise _err("the sweep spec needs scenario = NAME or PATH")
    if "allocators" not in raw:
        raise _err("the sweep spec needs allocators = [NAME, ...]")
    scen = raw["scenario"]
    if not isinstance(scen, str):
        raise _err(f"scenario = {shorten(scen)} is not valid: expected a built-in name or the "
                   "path of a scenario file, as a string")
    if (isinstance(scen, str) and scen.endswith(".toml") and spec_dir is not None
            and not Path(scen).is_absolute() and (spec_dir / scen).is_file()):
        scen = str(spec_dir / scen)  # a path in the spec is relative to the spec's folder
    sc = load_scenario(scen)  # any loop: the keys are checked against its own table
    sets = raw.get("set", {})
    for name in ("set", "grid", "random"):
        if not isinstance(raw.get(name, {}), dict):
            raise _err(f"[{name}] must be a table of \"KEY\" = value")
    for k in sets:
        _field(k, sc)
    if sets:
        sc = sc.with_overrides(dict(sets))
    allocs = raw["allocators"]
    if isinstance(allocs, str):
        allocs = [allocs]
    if not isinstance(allocs, list) or not all(isinstance(a, str) for a in allocs):
        raise _err(f"allocators = {allocs!r}: expected a list of names")
    names = tuple(check_allocators(sc, allocs))
    dur = raw.get("duration", sc.get("sim.duration"))
    dur = _number("duration", dur)
    if not dur > 0:
        raise _err(f"duration = {dur:g} must be > 0")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(f"seed = {seed!r} must be an integer >= 0")
    samples = raw.get("samples", 0)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
        raise _err(f"samples = {shorten(samples)} must be an integer >= 0")
    if samples * len(names) > MAX_RUNS:
        raise _err(f"samples = {samples} gives more than the ceiling of {MAX_RUNS:.0e} runs; "
                   "use fewer samples")
    for k in list(raw.get("grid", {})) + list(raw.get("random", {})):
        if k == "allocator.name":
            raise _err("allocator.name cannot be an axis; list the methods in allocators = "
                       "[...] (every run is done with each)")
    grid = tuple(_grid_axis(sc, k, v) for k, v in raw.get("grid", {}).items())
    rnd = tuple(_random_axis(sc, k, v) for k, v in raw.get("random", {}).items())
    dup = {a.key for a in grid} & {a.key for a in rnd}
    if dup:
        raise _err(f"key {sorted(dup)[0]!r} is both a grid and a random axis; give it once")
    # an axis replaces a set value (a draw with offset = true is added to it: that is kept)
    both = sorted(({a.key for a in grid} | {a.key for a in rnd if not a.offset}) & set(sets))
    if both:
        raise _err(f"key {both[0]!r} is both in [set] and an axis, which replaces the set value;"
                   " give it once (or draw with offset = true around the set value)")
    if rnd and samples == 0:
        raise _err("random axes need samples >= 1 (draws per grid point); samples = 0 means "
                   "grid only")
    if samples and not rnd:
        raise _err(f"samples = {samples} without [random] axes would repeat identical runs; "
                   "add random axes or set samples = 0")
    n_runs = math.prod(len(a.values) for a in grid) * max(1, samples) * len(names)
    if n_runs > MAX_RUNS:
        raise _err(f"the sweep has {n_runs:.3g} runs, beyond the ceiling of {MAX_RUNS:.0e}; "
                   "use fewer grid values, samples or allocators")
    _check_longest_run(sc, dur, grid)
    return SweepSpec(scen, names, dur, seed, samples, dict(sets), grid, rnd,
                     base=json.loads(json.dumps(sc.data)), text=text)


def _check_longest_run(sc, duration: float, grid: tuple[GridAxis, ...]) -> None:
    """A run past the simulator's ceilings is bad input before the sweep starts, not a
    failed row: checked for the longest one the grid gives (longest duration, smallest
    step and recording interval)."""
    worst: dict[str, Any] = {"sim.duration": duration}
    for a in grid:
        if a.key == "sim.duration":
            worst[a.key] = max(a.values)
        elif a.key == "sim.dt":
            worst[a.key] = min(a.values)
        elif a.key == "sim.every":
            worst[a.key] = min((v for v in a.values if v), default=0)
    big = sc.with_overrides(worst)
    if sc.loop.runner:  # a loop family: its own columns (the 3-D loop's per rotor)
        geo = geometry_from_section(big.data["vehicle"])
        _check_size(big.get("sim.duration"), big.get("sim.dt"), big.get("sim.every"),
                    n_columns(geo.n_rotors, geo.n_tilts))
        return
    check_size(big)



def _as_toml(spec: SweepSpec) -> str:
    d = spec.to_dict()
    lines = [f"scenario = {json.dumps(d['scenario'])}",
             f"allocators = {json.dumps(d['allocators'])}",
             f"duration = {d['duration']!r}", f"seed = {d['seed']}", f"samples = {d['samples']}"]
    for table in ("set", "grid"):
        if d[table]:
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {json.dumps(v)}" for k, v in d[table].items()]
    if d["random"]:
        lines.append("[random]")
        for k, v in d["random"].items():
            dist = next(x for x in _DISTRIBUTIONS if x in v)
            lines.append(f"{json.dumps(k)} = {{ {dist} = {json.dumps(v[dist])}, "
                         f"offset = {'true' if v['offset'] else 'false'} }}")
    return "\n".join(lines) + "\n"


