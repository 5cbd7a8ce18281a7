"""Scenarios: the built-in TOML files, their validation and ``--set KEY=VALUE`` overrides.

Every default of design section 3 lives in ``alloc/scenarios/*.toml``; this module is the
one place that loads, checks and turns them into the flat vectors the compiled loop reads.
"""

from __future__ import annotations

import copy
import difflib
import importlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import tilt3d  # noqa: F401 - registers the 3-D loop (fl3d)
from .allocators.base import make_allocator
from .errors import ConfigError, shorten
from .io import parse_toml, read_input
from .loops import LOOPS, SATURATION_MODELS, LoopSpec, get_loop
from .references import REFERENCE_KINDS, Reference, get_reference_kind
from .vehicle import Vehicle

__all__ = ["Scenario", "load_scenario", "resolve_scenario", "builtin_scenarios", "SCENARIO_KEYS",
           "to_toml"]

# keys of a scenario file besides its [sections]; ``base`` is resolved before validation
TOP_LEVEL = ("name", "description", "loop")


def _fmt(v: float) -> str:
    """A bound as short as it can be shown without changing its value (``pi/2`` is not
    1.5708: that value lies beyond it)."""
    g = f"{v:g}"
    return g if float(g) == v else repr(float(v))


_REQUIRED = object()  # a key every scenario file must give
#: one immutable Reference per distinct [reference] table (its flyable check, winding and
#: kernel vector are computed once: scenarios derived by overrides mostly share the path)
_REFERENCES: dict[str, Reference] = {}


def _frozen(v: Any) -> Any:
    """A value as exact nested tuples (numpy's repr would abbreviate a long array)."""
    if isinstance(v, (list, tuple, np.ndarray)):
        return tuple(_frozen(x) for x in v)
    return float(v) if isinstance(v, (np.floating, np.integer)) else v


@dataclass(frozen=True)
class _Field:
    kind: str                 # float, int, bool, str, floats
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False     # lo itself not accepted
    hi_open: bool = False     # hi itself not accepted
    length: int | None = None  # for floats; None = the loop's number of gains, -1 = any
    choices: tuple[str, ...] = ()
    allow_inf: bool = False
    unit: str = ""            # shown by `tiltalloc scenarios`
    help: str = ""
    default: Any = _REQUIRED  # a key a file may leave out (None: "the controller's value")
    what: str = ""            # describes a str field without choices

    def describe(self) -> str:
        if self.kind == "str" and self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind == "str":
            return self.what or "a string"
        if self.kind == "bool":
            return "true or false"
        rng = ""
        if self.lo > -math.inf:
            rng = f" {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if self.hi < math.inf:
            rng += f"{' and' if rng else ''} {'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        if self.kind == "floats":
            n = ("the loop's number of" if self.length is None
                 else "one or more" if self.length == -1 else str(self.length))
            return f"{n} comma-separated numbers{',' if rng else ''}{' each' + rng if rng else ''}"
        what = "an integer" if self.kind == "int" else "a number"
        return what + rng + (" or inf" if self.allow_inf else "")

    def explain(self) -> str:
        """Accepted values, unit, meaning and default (the ``tiltalloc scenarios`` line)."""
        out = self.describe()
        if self.unit:
            out += f" [{self.unit}]"
        if self.help:
            out += f": {self.help}"
        if self.default is not _REQUIRED and self.default is not None:
            d = self.default
            d = ",".join(f"{x:g}" for x in d) if isinstance(d, list) else d
            out += f" (default {d:g})" if isinstance(d, float) else f" (default {d})"
        return out


POS = dict(lo=0.0, lo_open=True)
NONNEG = dict(lo=0.0)
SCENARIO_KEYS: dict[str, _Field] = {
    "vehicle.mass": _Field("float", **POS, unit="kg"),
    "vehicle.k_f": _Field("float", **POS, unit="N s^2",
                          help="thrust coefficient: thrust K_F omega^2"),
    "vehicle.inertia_top": _Field("float", **POS, unit="kg m^2"),
    "vehicle.inertia_bottom": _Field("float", **POS, unit="kg m^2"),
    "vehicle.theta": _Field("float", lo=0.0, lo_open=True, hi=math.pi / 2, hi_open=True,
                            unit="rad", help="propeller angle"),
    "reference.kind": _Field("str", choices=("circle", "fourier")),
    "controller.gains": _Field("floats", length=None),
    "controller.effectiveness": _Field("str", choices=("exact", "paper_eq27")),
    "controller.hold_gain": _Field("float", lo=0.0, unit="1/s",
                                  help="split-holding preference: rate per rad of mid-line error"),
    "controller.hold_gain2": _Field("float", lo=0.0, unit="1/s^2",
                                   help="fl4 only: second gain of the preference (per rad "
                                        "of mid-line error)"),
    "controller.sampled": _Field("bool"),
    "plant.saturation": _Field("str", choices=tuple(SATURATION_MODELS)),
    "limits.omega_min": _Field("float", lo=0.0, unit="rad/s"),
    "limits.omega_max": _Field("float", lo=0.0, lo_open=True, allow_inf=True, unit="rad/s"),
    "limits.rate_gain": _Field("float", **POS, unit="1/s",
                               help="gamma of the rate bound omega' >= -gamma (omega - omega_min)"),
    "limits.tilt_rate": _Field("float", lo=0.0, lo_open=True, allow_inf=True, unit="rad/s",
                               help="bound on |alpha'|"),
    "initial.position": _Field("floats", length=2, unit="m"),
    "initial.velocity": _Field("floats", length=2, unit="m/s"),
    "initial.omega": _Field("floats", length=2, unit="rad/s"),
    "initial.alpha": _Field("float", unit="rad"),
    "initial.domega": _Field("floats", length=2, unit="rad/s^2", help="fl4 only"),
    "initial.dalpha": _Field("float", unit="rad/s", help="fl4 only"),
    "sim.dt": _Field("float", lo=0.0, lo_open=True, hi=1.0, unit="s"),
    "sim.duration": _Field("float", lo=0.0, lo_open=True, unit="s"),
    "sim.every": _Field("int", lo=0, hi=1e18),
    "allocator.name": _Field("str", what="an allocator name (see allocators above)"),
    "allocator.epsilon": _Field("float", lo=0.0, lo_open=True),
    "allocator.weights": _Field("floats", length=3, lo=0.0, lo_open=True),
    "allocator.output_weights": _Field("floats", length=2, lo=0.0, lo_open=True),
    "allocator.use_preference": _Field("bool"),
    "allocator.max_iter": _Field("int", lo=1, hi=1e6),
    # --- realism (alloc/loops/realism.py): every one off by default ----------------------
    "plant.mass": _Field("float", **POS, unit="kg", default=None,
                         help="the plant's mass (left out: vehicle.mass)"),
    "plant.k_f": _Field("floats", length=2, **POS, unit="N s^2", default=None,
                        help="the plant's thrust coefficient per propeller (left out: "
                             "vehicle.k_f)"),
    "plant.inertia_top": _Field("float", **POS, unit="kg m^2", default=None,
                                help="the plant's top disc inertia (left out: the vehicle's)"),
    "plant.inertia_bottom": _Field("float", **POS, unit="kg m^2", default=None,
                                   help="the plant's bottom disc inertia (left out: the "
                                        "vehicle's)"),
    "plant.theta": _Field("float", lo=0.0, lo_open=True, hi=math.pi / 2 - 1e-9, unit="rad",
                          default=None, help="the plant's propeller angle (left out: the "
                                             "vehicle's)"),
    "motor.time_constant": _Field("float", **NONNEG, unit="s", default=0.0,
                                  help="first-order lag from commanded to realised omega "
                                       "(0 = ideal motors)"),
    "motor.max_rate": _Field("float", **POS, allow_inf=True, unit="rad/s^2", default=math.inf,
                             help="cap on |omega'| in the plant; in fl3 also an allocation "
                                  "bound (inf = none)"),
    "fault.time": _Field("float", **NONNEG, allow_inf=True, unit="s", default=math.inf,
                         help="time of the propeller fault (inf = none)"),
    "fault.propeller": _Field("int", lo=1, hi=2, default=2, help="the failing propeller"),
    "fault.kind": _Field("str", choices=("loss", "stuck"), default="loss",
                         help="loss: thrust x effectiveness; stuck: omega held"),
    "fault.effectiveness": _Field("float", lo=0.0, hi=1.0, default=0.0,
                                  help="thrust fraction left after a loss"),
    "fault.detection_delay": _Field("float", **NONNEG, allow_inf=True, unit="s", default=0.0,
                                    help="when the controller learns of the fault, after it "
                                         "(inf = never)"),
    "controller.rate": _Field("float", **NONNEG, unit="Hz", default=0.0,
                              help="sampled controller with zero-order hold (0 = continuous); "
                                   "1/rate a whole multiple of sim.dt"),
    "controller.delay": _Field("int", **NONNEG, hi=10_000, unit="samples", default=0,
                               help="delay of the controller's output (needs a rate)"),
    "noise.position": _Field("float", **NONNEG, unit="m", default=0.0,
                             help="std of the measured position's noise"),
    "noise.velocity": _Field("float", **NONNEG, unit="m/s", default=0.0,
                             help="std of the measured velocity's noise"),
    "noise.omega": _Field("float", **NONNEG, unit="rad/s", default=0.0,
                          help="std of the measured propeller speeds' noise"),
    "noise.tilt": _Field("float", **NONNEG, unit="rad", default=0.0,
                         help="std of the measured tilt's noise"),
    "noise.seed": _Field("int", lo=0, hi=2.0 ** 53, default=0,
                         help="seed of the noise (same seed, same run bit for bit)"),
    "disturbance.force": _Field("floats", length=2, unit="N", default=[0.0, 0.0],
                                help="constant wind force in the world frame"),
    "disturbance.gust_amplitude": _Field("float", **NONNEG, unit="N", default=0.0,
                                         help="sinusoidal gust along the force's direction"),
    "disturbance.gust_frequency": _Field("float", **NONNEG, unit="Hz", default=0.0,
                                         help="frequency of the gust"),
}

#: the realism sections, which a scenario file may leave out
REALISM_SECTIONS = ("motor", "fault", "noise", "disturbance")

_FAMILY_KEYS: dict[str, dict[str, _Field]] = {}


def loop_keys(loop: LoopSpec) -> dict[str, _Field]:
    """The key table of a loop: :data:`SCENARIO_KEYS` for the planar loops, else the table of
    the loop family's own key module (:attr:`LoopSpec.keys`, e.g. the 3-D loop's)."""
    if not loop.keys:
        return SCENARIO_KEYS
    table = _FAMILY_KEYS.get(loop.keys)
    if table is None:
        mod = importlib.import_module(loop.keys)
        table = _FAMILY_KEYS[loop.keys] = {k: _Field(**spec) for k, spec in mod.KEYS.items()}
    return table


def _keys_of(d: dict[str, Any]) -> dict[str, _Field]:
    """The key table of a scenario's data (the planar one when its loop is unknown)."""
    name = d.get("loop") if isinstance(d, dict) else None
    return loop_keys(LOOPS[name]) if isinstance(name, str) and name in LOOPS else SCENARIO_KEYS


_REF_FIELD = {
    "float+": _Field("float", **POS),
    "floats2": _Field("floats", length=2),
    "floats*": _Field("floats", length=-1),
    "sign": _Field("int", lo=-1, hi=1),
}


def reference_keys(kind: str) -> dict[str, _Field]:
    """The ``reference.*`` keys of one reference kind (besides ``reference.kind``)."""
    cls = get_reference_kind(kind)
    return {f"reference.{k}": _REF_FIELD[spec[0]] for k, spec in cls.keys.items()}


def _parse(key: str, f: _Field, raw: Any, n_gains: int) -> Any:
    """Turn a TOML value or a --set string into the field's type, checking its range."""
    shown = shorten(raw)
    bad = f"{key}={shown} is not valid: expected {f.describe()}"
    if raw is None and f.default is None:
        return None  # "the controller's value"
    if f.kind == "str":
        if not isinstance(raw, str) or (f.choices and raw not in f.choices):
            raise ConfigError(bad)
        return raw
    if f.kind == "bool":
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.lower() in ("true", "false", "1", "0", "yes", "no"):
            return raw.lower() in ("true", "1", "yes")
        raise ConfigError(bad)

    def number(x: Any) -> float:
        def why(text: str) -> ConfigError:
            return ConfigError(f"{key}={shown} is not valid: {text}; expected {f.describe()}")

        if isinstance(x, bool) or not isinstance(x, (int, float, str)):
            raise ConfigError(bad)
        try:
            v = float(x)
        except (TypeError, ValueError, OverflowError):
            raise why(f"{shorten(x, 30)} is not a number") from None
        if math.isnan(v):
            raise why("nan is not a finite number")
        if math.isinf(v) and not f.allow_inf:
            raise why(f"{shorten(x, 30)} is not a finite number")
        if (v < f.lo or (f.lo_open and v == f.lo) or v > f.hi
                or (f.hi_open and v == f.hi)):
            raise ConfigError(bad)
        return v

    if f.kind == "floats":
        items = raw.split(",") if isinstance(raw, str) else raw
        if not isinstance(items, (list, tuple)):
            raise ConfigError(bad)
        want = n_gains if f.length is None else f.length
        if want == -1:
            if not items:
                raise ConfigError(bad)
        elif len(items) != want:
            raise ConfigError(f"{key}={shown} is not valid: expected {want} comma-separated "
                              f"numbers, got {len(items)}")
        return [number(x) for x in items]
    v = number(raw)
    if f.kind == "int":
        if v != int(v):
            raise ConfigError(bad)
        return int(v)
    return v


def _check_hurwitz(gains: list[float], key: str = "controller.gains") -> None:
    """The error dynamics s^n + k1 s^(n-1) + ... + kn must be stable: other gains make the
    tracking error grow whatever the allocator, so they are bad input, not a run."""
    roots = np.roots([1.0, *gains])
    if not np.all(roots.real < 0):
        raise ConfigError(f"{key}={','.join(f'{g:g}' for g in gains)} is not valid: "
                          "s^n + k1 s^(n-1) + ... + kn has a root with real part "
                          f"{max(r.real for r in roots):.3g} >= 0; expected gains that make it "
                          "Hurwitz (all positive and, for 3 gains, k1 k2 > k3), e.g. 3,3,1")


def check_start_speeds(key: str, omega, limits: dict[str, Any]) -> None:
    """A start whose propeller speeds lie outside the scenario's own limits is bad input
    (every run would start at a limit); the bounds are closed, ``omega = omega_min`` is
    inside.  ``key`` names where the speeds come from."""
    lo, hi = float(limits["omega_min"]), float(limits["omega_max"])
    bad = [(i, float(w)) for i, w in enumerate(omega, 1) if not lo <= float(w) <= hi]
    if bad:
        i, w = bad[0]
        side = f"above limits.omega_max={_fmt(hi)}" if w > hi else \
            f"below limits.omega_min={_fmt(lo)}"
        raise ConfigError(f"{key}={','.join(f'{float(x):.6g}' for x in omega)} is not valid: "
                          f"omega{i} = {w:.6g} rad/s is {side}; expected each in "
                          f"[{_fmt(lo)}, {_fmt(hi)}] rad/s, the scenario's own limits")


def builtin_scenarios() -> dict[str, Path]:
    """Names and files of the scenarios shipped with the package."""
    root = resources.files("tiltalloc.alloc.scenarios")
    return {Path(str(p)).stem: Path(str(p)) for p in sorted(root.iterdir(), key=str)
            if str(p).endswith(".toml")}


@dataclass
class Scenario:
    """A validated scenario: nested dict ``data`` plus the objects it describes."""

    data: dict[str, Any]
    overrides: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.validate()

    # -- access --------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def loop(self) -> LoopSpec:
        return get_loop(self.data["loop"])

    def get(self, key: str) -> Any:
        sec, _, k = key.partition(".")
        return self.data[sec][k]

    @property
    def vehicle(self) -> Vehicle:
        v = self.data["vehicle"]
        return Vehicle(v["mass"], v["k_f"], v["inertia_top"], v["inertia_bottom"], v["theta"])

    @property
    def plant(self) -> Vehicle:
        """The plant's own model: ``[plant]`` overrides, the controller's ``[vehicle]`` for
        the keys left out (``k_f`` is the first propeller's; :meth:`parameter_vector` has
        both)."""
        v, p = self.data["vehicle"], self.data["plant"]

        def pick(k):
            return v[k] if p.get(k) is None else p[k]

        kf = v["k_f"] if p.get("k_f") is None else p["k_f"][0]
        return Vehicle(pick("mass"), kf, pick("inertia_top"), pick("inertia_bottom"),
                       pick("theta"))

    @property
    def motor(self) -> bool:
        """Whether a motor lag is on (it adds the realised speeds as states)."""
        return self.data["motor"]["time_constant"] > 0

    @property
    def state_names(self) -> tuple[str, ...]:
        """The state layout of this scenario's loop (with the motor states when on)."""
        return self.loop.state_layout(self.motor)

    @property
    def reference(self) -> Reference:
        """The reference path this scenario flies (``reference.kind``)."""
        ref = self.__dict__.get("_reference")
        if ref is None:
            r = self.data["reference"]
            key = repr(sorted((k, _frozen(v)) for k, v in r.items()))
            ref = _REFERENCES.get(key)
            if ref is None:
                ref = REFERENCE_KINDS[r["kind"]].from_section(r)
                if len(_REFERENCES) >= 64:
                    _REFERENCES.pop(next(iter(_REFERENCES)))
                _REFERENCES[key] = ref
            self.__dict__["_reference"] = ref
        return ref

    @property
    def allocator_name(self) -> str:
        return self.data["allocator"]["name"]

    def allocator_options(self) -> dict[str, Any]:
        return {k: v for k, v in self.data["allocator"].items() if k != "name"}

    # -- validation and overrides --------------------------------------------------------
    def validate(self) -> None:
        """Check every key as strictly as ``--set`` does: unknown keys and sections, values
        of the wrong type or out of range are :class:`ConfigError` (with "did you mean")."""
        d = self.data
        if not isinstance(d, dict):
            raise ConfigError(f"a scenario is a TOML table, got {shorten(d)}")
        if _keys_of(d) is SCENARIO_KEYS:  # a loop family checks its own (_validate_family)
            _check_structure(d)
        for k in ("name", "description"):
            if not isinstance(d.get(k, ""), str):
                raise ConfigError(f"{k} = {shorten(d[k])} is not valid: expected a string")
        if "name" not in d:
            raise ConfigError("the scenario has no name; give name = \"...\"")
        d.setdefault("description", "")
        if "loop" not in d:
            raise ConfigError(f"scenario {d['name']!r} lacks the key loop (start from a "
                              f"built-in with base = \"fl3\" to give only what differs)")
        if not isinstance(d["loop"], str):
            raise ConfigError(f"loop = {shorten(d['loop'])} is not valid: expected one of "
                              + ", ".join(_loop_names()))
        loop = get_loop(d["loop"])
        if loop.keys:  # a loop family with its own keys (the 3-D loop)
            self._validate_family(loop)
            return
        ref = d.setdefault("reference", {})
        ref.setdefault("kind", "circle")  # the paper's, and the first landing's files
        ref["kind"] = _parse("reference.kind", SCENARIO_KEYS["reference.kind"], ref["kind"], 0)
        _fill_keys(d, SCENARIO_KEYS, loop.n_gains, "fl3")
        rkeys = reference_keys(ref["kind"])
        for k in list(ref):
            key = f"reference.{k}"
            if k == "kind":
                continue
            if key not in rkeys:
                raise ConfigError(f"{shorten(key)} does not apply to reference.kind="
                                  f"{ref['kind']}; its keys: {', '.join(rkeys)}")
            ref[k] = _parse(key, rkeys[key], ref[k], loop.n_gains)
        self.__dict__.pop("_reference", None)
        self.reference.check_flyable()
        _check_hurwitz(self.data["controller"]["gains"])
        lim = self.data["limits"]
        if lim["omega_max"] <= lim["omega_min"]:
            raise ConfigError(f"limits.omega_max={lim['omega_max']:g} must exceed "
                              f"limits.omega_min={lim['omega_min']:g}")
        if "omega" in loop.initial_keys or self.data["motor"]["time_constant"] > 0:
            check_start_speeds("initial.omega", self.data["initial"]["omega"], lim)
        v = self.data["vehicle"]
        if math.isclose(v["inertia_top"], v["inertia_bottom"]):
            raise ConfigError("vehicle.inertia_top must differ from vehicle.inertia_bottom "
                              "(r = 1 leaves the tilt no effect on the thrust direction)")
        self._validate_realism(loop)

    def _validate_family(self, loop: LoopSpec) -> None:
        """Each key of the family's table as strictly as the planar ones, then the family's
        checks across keys (its key module's ``check``)."""
        d = self.data
        keys = loop_keys(loop)
        _check_structure(d, keys, importlib.import_module(loop.keys).SECTION_LISTS)
        _fill_keys(d, keys, loop.n_gains, _family_base(loop))
        for key in ("controller.gains", "controller.attitude_gains"):
            if key in keys:
                _check_hurwitz(self.get(key), key)
        importlib.import_module(loop.keys).check(d)

    def _validate_realism(self, loop: LoopSpec) -> None:
        """The realism keys' constraints that involve more than one key."""
        pl = self.plant
        if math.isclose(pl.inertia_top, pl.inertia_bottom):
            raise ConfigError("plant.inertia_top must differ from plant.inertia_bottom "
                              "(r = 1 leaves the tilt no effect on the thrust direction)")
        c = self.data["controller"]
        dt = self.data["sim"]["dt"]
        if c["rate"] > 0:
            n = 1.0 / (c["rate"] * dt)
            if abs(n - round(n)) > 1e-9 * max(n, 1.0) or round(n) < 1:
                raise ConfigError(f"controller.rate={c['rate']:g} is not valid: its period "
                                  f"1/rate = {1.0 / c['rate']:g} s must be a whole multiple "
                                  f"of sim.dt = {dt:g} s")
            if c["sampled"] and round(n) != 1:
                raise ConfigError("controller.sampled=true means controller.rate = 1/sim.dt; "
                                  f"give one of the two, not rate={c['rate']:g} as well")
        if c["delay"] > 0 and not (c["rate"] > 0 or c["sampled"]):
            raise ConfigError(f"controller.delay={c['delay']} needs a sampled controller: "
                              "set controller.rate (Hz) too")
        mot = self.data["motor"]
        if loop.tilt_scheduled and mot["max_rate"] < math.inf and mot["time_constant"] == 0:
            raise ConfigError(f"motor.max_rate in the {loop.name} loop needs "
                              "motor.time_constant > 0 (its input is omega^2 itself)")
        d = self.data["disturbance"]
        if d["gust_amplitude"] > 0 and not any(d["force"]):
            raise ConfigError("disturbance.gust_amplitude > 0 needs a nonzero "
                              "disturbance.force: the gust blows along its direction")

    def with_overrides(self, assignments: list[str] | list[tuple[str, Any]] | dict[str, Any]
                       ) -> Scenario:
        """A copy with the assignments applied and validated: ``"KEY=VALUE"`` strings,
        ``(key, value)`` pairs, or a dict; a later one of a key wins."""
        if isinstance(assignments, (str, bytes)) or not isinstance(
                assignments, (dict, list, tuple)):
            raise TypeError(f"overrides = {shorten(assignments)}: expected a dict, or a list "
                            "of \"KEY=VALUE\" strings or (key, value) pairs")
        bad = [a for a in ([] if isinstance(assignments, dict) else assignments)
               if not (isinstance(a, str) or (isinstance(a, tuple) and len(a) == 2
                                              and isinstance(a[0], str)))]
        if bad or (isinstance(assignments, dict)
                   and not all(isinstance(k, str) for k in assignments)):
            raise TypeError(f"overrides: {shorten(bad[0] if bad else list(assignments))} is not "
                            "valid: expected a \"KEY=VALUE\" string or a (key, value) pair")
        data = copy.deepcopy(self.data)
        items = (assignments.items() if isinstance(assignments, dict)
                 else [a if isinstance(a, tuple) else _split_assignment(a)
                       for a in assignments])
        done = list(self.overrides)
        items = list(items)
        # a new reference kind starts its section afresh, whatever order the keys came in
        for key, value in items:
            if key == "reference.kind" and _keys_of(data) is SCENARIO_KEYS:
                kind = _parse(key, SCENARIO_KEYS[key], value, 0)
                if kind != data["reference"].get("kind", "circle"):
                    data["reference"] = {"kind": kind}
        table = _keys_of(data)
        planar = table is SCENARIO_KEYS
        for key, value in items:
            sec, _, k = key.partition(".")
            if key not in table and not (planar and sec == "reference" and key in
                                         reference_keys(data["reference"]["kind"])):
                accepted = list(table) + (list(reference_keys(data["reference"]["kind"]))
                                          if planar else [])
                close = difflib.get_close_matches(key, accepted, n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise ConfigError(f"unknown key {shorten(key)}{hint}; accepted: "
                                  + ", ".join(accepted))
            data.setdefault(sec, {})[k] = value
            done.append(f"{key}={value}")
        return Scenario(data, done)

    # -- what the compiled loop reads ----------------------------------------------------
    def parameter_vector(self) -> np.ndarray:
        """The kernels' parameter vector ``P``, packed by the loop (:meth:`LoopSpec.pack`;
        the layout: :mod:`tiltalloc.alloc.loops.params`)."""
        return self.loop.pack(self)

    def reference_parameters(self) -> np.ndarray:
        """The reference's vector for the compiled loop (``references.kernel``)."""
        return self.reference.kernel_parameters()

    def initial_state(self) -> np.ndarray:
        """The loop's state vector at t = 0 (the loop spec picks the ``[initial]`` keys)."""
        return self.loop.initial_state(self.data["initial"], self.motor)

    def flat(self) -> dict[str, Any]:
        """Every parameter as ``section.key -> value`` (for reports and JSON)."""
        keys = loop_keys(self.loop)
        out = {k: self.get(k) for k in keys}
        if keys is not SCENARIO_KEYS:
            return out
        out.update({f"reference.{k}": v for k, v in self.data["reference"].items()
                    if k != "kind"})
        return out


def _split_assignment(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set takes KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def _loop_names() -> list[str]:
    return list(LOOPS)


def _fill_keys(d: dict[str, Any], keys: dict[str, _Field], n_gains: int, base: str) -> None:
    """Every key of the table parsed in place, its default where a file leaves it out (a
    ConfigError for a required key, naming a built-in ``base`` to start from)."""
    for key, f in keys.items():
        sec, _, k = key.partition(".")
        table = d.setdefault(sec, {})
        if not isinstance(table, dict):
            raise ConfigError(f"[{sec}] must be a table of keys")
        if k not in table:
            if f.default is _REQUIRED:
                raise ConfigError(f"scenario {d['name']!r} lacks the key {key} (start from a "
                                  f"built-in with base = \"{base}\" to give only what "
                                  "differs)")
            table[k] = copy.deepcopy(f.default)
        table[k] = _parse(key, f, table[k], n_gains)


def _family_base(loop: LoopSpec) -> str:
    """A built-in scenario of the loop, to name as a ``base``."""
    for name, path in builtin_scenarios().items():
        if f'loop = "{loop.name}"' in path.read_text(encoding="utf-8"):
            return name
    return loop.name


def _sections(keys: dict[str, _Field] | None = None,
              lists: dict[str, tuple[str, ...]] | None = None) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {"reference": set()}
    for key in keys or SCENARIO_KEYS:
        sec, _, k = key.partition(".")
        out.setdefault(sec, set()).add(k)
    for sec, names in (lists or {}).items():
        out.setdefault(sec, set()).update(names)
    if keys is not None and keys is not SCENARIO_KEYS:
        return out
    for kind in REFERENCE_KINDS:
        out["reference"] |= {k.partition(".")[2] for k in reference_keys(kind)}
    out["reference"].add("kind")
    return out


def _check_structure(d: dict[str, Any], keys: dict[str, _Field] | None = None,
                     lists: dict[str, tuple[str, ...]] | None = None) -> None:
    """Unknown top-level keys and sections, and sections that are not tables, are errors."""
    sections = _sections(keys, lists)
    leaves = {k: f"[{sec}] {k}" for sec, ks in sections.items() for k in ks}
    for top, value in d.items():
        if top in TOP_LEVEL:
            continue
        if top in sections:
            if not isinstance(value, dict):
                raise ConfigError(f"{top} = {shorten(value)} is not valid: expected a table "
                                  f"[{top}] with keys {', '.join(sorted(sections[top]))}")
            for k in value:
                if k not in sections[top]:
                    names = [f"{top}.{x}" for x in sorted(sections[top])]
                    close = difflib.get_close_matches(f"{top}.{k}", names, n=1)
                    hint = f" (did you mean {close[0]}?)" if close else ""
                    raise ConfigError(f"unknown key {shorten(f'{top}.{k}')} in the scenario "
                                      f"file{hint}; [{top}] accepts: {', '.join(names)}")
            continue
        if isinstance(value, dict):
            close = difflib.get_close_matches(top, list(sections), n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            shown = top if len(top) <= 40 and top.isprintable() else shorten(top, 40)
            raise ConfigError(f"unknown section [{shown}]{hint}; accepted: "
                              + ", ".join(f"[{x}]" for x in sections))
        close = difflib.get_close_matches(top, list(TOP_LEVEL) + ["base"], n=1)
        if not close:
            close = [leaves[c] for c in difflib.get_close_matches(top, list(leaves), n=1)]
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise ConfigError(f"unknown key {shorten(top, 40)} in the scenario file{hint}; "
                          "accepted at the top: base, " + ", ".join(TOP_LEVEL)
                          + ", then the sections " + ", ".join(f"[{x}]" for x in sections))


def _read_toml(path: Path) -> dict[str, Any]:
    return parse_toml(read_input(path, "scenario file"), f"scenario file {path}")


def _check_toml_types(data: dict[str, Any], path: Path) -> None:
    """A TOML string is not a number: ``mass = "2.0"`` in a file is bad input (only
    ``--set``, whose values are all text, parses numbers from strings)."""
    for sec, table in data.items():
        if not isinstance(table, dict):
            continue
        for k, v in table.items():
            key = f"{sec}.{k}"
            f = SCENARIO_KEYS.get(key)
            numeric = (k != "kind") if sec == "reference" else (
                f is not None and f.kind in ("float", "int", "floats", "bool"))
            if numeric and (isinstance(v, str) or (isinstance(v, list) and any(
                    isinstance(x, str) for x in v))):
                what = "true or false" if f is not None and f.kind == "bool" else "numbers"
                raise ConfigError(f"{key} = {shorten(v)} in {path} is a TOML string; "
                                  f"expected {what} without quotes (e.g. {k} = "
                                  f"{_unquoted(v)})")


def _unquoted(v: Any) -> str:
    """``v`` as the TOML value the user meant (``"3,3,1"`` -> ``[3, 3, 1]``)."""
    items = v if isinstance(v, list) else str(v).split(",")
    text = ", ".join(str(x).strip() for x in items)
    return f"[{text}]" if isinstance(v, list) or len(items) > 1 else text


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def to_toml(data: dict[str, Any]) -> str:
    """A scenario's nested dict as TOML text (that :func:`load_scenario` reads back equal)."""
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict) and v is not None:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{_toml_key(k)}]")
            tables = []
            for kk, vv in v.items():
                if isinstance(vv, list) and vv and all(isinstance(x, dict) for x in vv):
                    tables.append((kk, vv))  # [[vehicle.rotor]]: after the section's keys
                    continue
                if isinstance(vv, dict) or vv is None:
                    continue  # no sub-tables; None = left out (the key's default)
                lines.append(f"{_toml_key(kk)} = {_toml_value(vv)}")
            for kk, items in tables:
                for item in items:
                    lines.append(f"\n[[{_toml_key(k)}.{_toml_key(kk)}]]")
                    lines.extend(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in item.items()
                                 if b is not None)
    return "\n".join(lines) + "\n"


def _resolve_base(data: dict[str, Any], seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """A file that says ``base = "fl3"`` gives only what differs from that scenario."""
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"base = {base!r} is not valid: expected the name of a built-in "
                          "scenario")
    files = builtin_scenarios()
    if base not in files or base in seen:
        raise ConfigError(f"base = {shorten(base)} is not valid: expected one of "
                          f"{', '.join(files)}"
                          + (" (a scenario cannot be its own base)" if base in seen else ""))
    merged = _resolve_base(_read_toml(files[base]), seen + (base,))
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            sec = merged[key]
            if key == "reference" and value.get("kind", sec.get("kind", "circle")) != \
                    sec.get("kind", "circle") and isinstance(value.get("kind"), str):
                sec = {}  # another kind of path: none of the base's keys apply
            merged[key] = {**sec, **value}
        else:
            merged[key] = value
    return merged


def resolve_scenario(scenario: str | Path | Scenario, allocator: str | None = None,
                     overrides: list[str] | dict | None = None) -> Scenario:
    """Load a scenario, apply ``overrides`` and set its allocator (``None`` keeps the
    scenario's); :class:`ConfigError` if the allocator does not apply to the loop."""
    sc = load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(overrides)
    if allocator is not None:
        sc = sc.with_overrides({"allocator.name": allocator})
    make_allocator(sc.allocator_name, loop=sc.loop.name)  # ConfigError if it does not apply
    return sc


def load_scenario(name_or_path: str | Path | Scenario, overrides: list[str] | None = None
                  ) -> Scenario:
    """Load a built-in scenario by name (``tiltalloc scenarios``) or a TOML file by path."""
    if isinstance(name_or_path, Scenario):
        sc = name_or_path
    else:
        files = builtin_scenarios()
        path = files.get(str(name_or_path))
        builtin = path is not None
        if path is None:
            p = Path(name_or_path)
            text = str(name_or_path)
            if p.suffix == ".toml" or "/" in text or os.sep in text or p.exists():
                if not p.exists():
                    raise ConfigError(f"scenario file {shorten(text, 200)} does not exist; "
                                      f"give an existing .toml file or one of "
                                      f"{', '.join(files)}")
                if p.is_dir():
                    raise ConfigError(f"cannot read scenario file {p}: it is a directory")
                path = p
            else:
                raise ConfigError(f"unknown scenario {shorten(text)}; accepted: "
                                  f"{', '.join(files)} or a path to a .toml file")
        data = _read_toml(path)
        if not builtin:
            _check_toml_types(data, path)
            data.setdefault("name", path.stem)  # the file's own name, not its base's
            if "base" in data:
                data.setdefault("description", f"{path.name}: {data['base']} with changes")
        sc = Scenario(_resolve_base(data, (path.stem,) if builtin else ()))
    return sc.with_overrides(overrides) if overrides else sc
