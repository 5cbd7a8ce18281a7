"""What the battery runs: an allocator class, instance or registered name resolved to a
target, and the ``--tiltalloc-allocator`` spec that names one."""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.allocators import Allocator, available_allocators, make_allocator

from .thresholds import DURATION

__all__ = ["Target", "resolve_allocator", "load_spec", "run"]


@dataclass
class Target:
    """What the battery runs: where instances come from and what they claim."""

    label: str
    source: Any                  # an Allocator subclass, an instance or a registered name
    options: dict[str, Any]
    loops: tuple[str, ...]
    honours_limits: bool
    holds_split: bool
    any_shape: bool = False

    def make(self, scenario=None):
        """A fresh instance (the instance itself if one was given) with the scenario's
        ``[allocator]`` options under the explicit ones, as :func:`tiltalloc.simulate`
        builds a registered method."""
        if not isinstance(self.source, (str, type)):
            return self.source
        opts: dict[str, Any] = {}
        if scenario is not None:
            opts.update(load_scenario(scenario).allocator_options())
        opts.update(self.options)
        if isinstance(self.source, str):
            return make_allocator(self.source, **opts)
        try:
            inspect.signature(self.source).bind(**opts)
        except TypeError:  # a class whose __init__ takes no scenario options
            opts = dict(self.options)
        except ValueError:  # no signature to inspect
            pass
        return self.source(**opts)


def resolve_allocator(allocator, options: dict[str, Any] | None = None) -> Target:
    """Turn an Allocator subclass, an instance or a registered name into a battery target.

    Raises
    ------
    TypeError
        For anything else; :class:`~tiltalloc.UnknownAllocatorError` for an unknown name.
    """
    opts = dict(options or {})
    if isinstance(allocator, Target):
        return allocator
    if isinstance(allocator, str):
        proto, label = make_allocator(allocator, **opts), allocator
    elif isinstance(allocator, type) and issubclass(allocator, Allocator):
        proto = allocator(**opts)
        # a subclass of a registered class inherits its name: call it by its own
        label = allocator.__dict__.get("name") or allocator.__name__
    elif isinstance(allocator, Allocator):
        if opts:
            raise TypeError("options go with an Allocator class or name, not an instance")
        proto = allocator
        label = allocator.name or type(allocator).__name__
    else:
        raise TypeError(f"expected an Allocator subclass, an Allocator instance or a "
                        f"registered allocator name, got {allocator!r}")
    return Target(label, allocator, opts, tuple(proto.loops),
                   bool(getattr(proto, "honours_limits", False)),
                   bool(getattr(proto, "holds_split", False)),
                   bool(getattr(proto, "any_shape", False)))


def run(scenario, allocator, overrides: dict[str, Any] | None = None,
         duration: float = DURATION):
    return simulate(scenario, allocator, duration=duration, overrides=overrides or None)


def _split_spec(spec: str) -> tuple[str | None, str]:
    mod, sep, attr = spec.partition(":")
    return (mod, attr) if sep else (None, spec)


def load_spec(spec: str, search: Sequence[str] = ()) -> Any:
    """The allocator a ``--tiltalloc-allocator`` value names: ``NAME`` (registered),
    ``package.module:Class`` or ``package.module:NAME`` (a name that module registers).

    Raises
    ------
    ValueError
        With one line saying what is wrong and what is accepted.
    """
    mod_name, attr = _split_spec(spec.strip())
    if not attr or (mod_name is not None and not mod_name):
        raise ValueError("empty module or name")
    if mod_name is not None:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not mod_name.startswith(exc.name):
                raise
            extra = [p for p in search if p not in sys.path]
            if not extra:
                raise ValueError(f"cannot import module {mod_name!r}") from None
            sys.path[:0] = extra  # the rootdir / invocation directory, as conftest files get
            try:
                mod = importlib.import_module(mod_name)
            except ModuleNotFoundError:
                raise ValueError(f"cannot import module {mod_name!r}") from None
        obj = getattr(mod, attr, None)
        if obj is None:
            if attr in available_allocators():
                return attr
            raise ValueError(f"module {mod_name!r} has no attribute {attr!r}, nor is {attr!r} "
                             "a registered allocator name")
        if isinstance(obj, Allocator) or (isinstance(obj, type) and issubclass(obj, Allocator)):
            return obj
        raise ValueError(f"{mod_name}:{attr} is a {type(obj).__name__}, not an Allocator "
                         "subclass or instance")
    if attr not in available_allocators():
        raise ValueError(f"unknown allocator {attr!r}; registered: "
                         f"{', '.join(available_allocators())}")
    return attr
