"""The pytest plugin installing tiltalloc brings (entry point ``pytest11``).

* Fixtures: ``tiltalloc_scenario`` (a loaded scenario; ``fl3`` unless parametrised
  indirectly with a name, or a ``(name, overrides)`` pair) and ``tiltalloc_run`` (a factory:
  ``tiltalloc_run(scenario=None, allocator=None, overrides=None, **simulate_options)``
  returns the :class:`~tiltalloc.SimulationResult`; the scenario defaults to
  ``tiltalloc_scenario``, an allocator may be a class, an instance or a registered name).
* ``--tiltalloc-allocator=SPEC`` (repeatable): add the conformance battery of
  :mod:`tiltalloc.testing` on that allocator to the session.  SPEC is a registered name
  (``pinv``), ``package.module:Class`` or ``package.module:NAME`` (a name the module
  registers when imported).

A session that does not ask for the battery gets nothing from the plugin but the two
fixtures and the option: it collects no item, imports no simulator (this module imports
only pytest at load time) and prints nothing.  Disable it with
``-p no:tiltalloc.pytest_plugin``.
"""

from __future__ import annotations

import types
from pathlib import Path
from typing import Any

import pytest

__all__ = ["tiltalloc_scenario", "tiltalloc_run"]

ACCEPTED = ("a registered allocator name (e.g. pinv), package.module:Class or "
            "package.module:NAME (a name that module registers)")
_TARGETS = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("tiltalloc", "tiltalloc conformance battery")
    group.addoption("--tiltalloc-allocator", action="append", default=[], metavar="SPEC",
                    dest="tiltalloc_allocator",
                    help="run tiltalloc's conformance battery on this allocator (repeatable): "
                         + ACCEPTED)


def pytest_configure(config: pytest.Config) -> None:
    specs = config.getoption("tiltalloc_allocator", default=None) or []
    if not specs:
        return
    from tiltalloc.testing import load_spec, resolve_allocator  # deferred: numba

    search = [str(config.invocation_params.dir), str(config.rootpath)]
    targets = []
    for spec in dict.fromkeys(specs):  # once each, in the order given
        try:
            obj = load_spec(spec, search)
            targets.append((spec, obj, resolve_allocator(obj)))
        except (ValueError, TypeError) as exc:
            raise pytest.UsageError(f"--tiltalloc-allocator={spec}: {exc}; accepted: "
                                    f"{ACCEPTED}") from None
        except Exception as exc:  # the user's module raised on import or construction
            raise pytest.UsageError(f"--tiltalloc-allocator={spec}: "
                                    f"{type(exc).__name__}: {exc}") from None
    config.stash[_TARGETS] = targets


def pytest_report_header(config: pytest.Config) -> list[str] | None:
    targets = config.stash.get(_TARGETS, None)
    if not targets:
        return None
    return [f"tiltalloc conformance battery: {t.label} (loops {', '.join(t.loops)}; claims "
            f"honours_limits={t.honours_limits}, holds_split={t.holds_split})"
            for _, _, t in targets]


class _BatteryModule(pytest.Module):
    """A module node whose object is built here, not imported from a file."""


@pytest.hookimpl(tryfirst=True)  # before -k / -m deselection sees the items
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    targets = config.stash.get(_TARGETS, None)
    if not targets:
        return
    from tiltalloc import testing  # deferred: numba (a session without the battery skips it)

    for spec, obj, _ in targets:
        mod = types.ModuleType(f"tiltalloc_conformance[{spec}]")
        mod.__file__ = testing.__file__
        mod.TestConformance = testing.conformance(obj, name="TestConformance")
        node = _BatteryModule.from_parent(session, path=Path(testing.__file__),
                                          nodeid=f"tiltalloc-conformance[{spec}]")
        node.obj = mod
        items.extend(session.genitems(node))


# --- fixtures -----------------------------------------------------------------------------

def _param(request) -> tuple[Any, dict[str, Any] | None]:
    p = getattr(request, "param", "fl3")
    if isinstance(p, tuple):
        name, overrides = p
        return name, overrides
    return p, None


@pytest.fixture
def tiltalloc_scenario(request):
    """A loaded :class:`~tiltalloc.Scenario`: ``fl3``, or what the test parametrises
    indirectly (a name, a TOML path, or a ``(name, {key: value})`` pair)::

        @pytest.mark.parametrize("tiltalloc_scenario", ["fl3", "fl4"], indirect=True)
        def test_mine(tiltalloc_scenario, tiltalloc_run): ...
    """
    from tiltalloc.alloc.scenario import load_scenario  # deferred: numba, as above

    name, overrides = _param(request)
    sc = load_scenario(name)
    return sc.with_overrides(overrides) if overrides else sc


@pytest.fixture
def tiltalloc_run(tiltalloc_scenario):
    """Factory running one simulation: ``tiltalloc_run(scenario=None, allocator=None,
    overrides=None, **options)`` -> :class:`~tiltalloc.SimulationResult`.

    ``scenario`` defaults to the ``tiltalloc_scenario`` fixture; ``allocator`` may be an
    Allocator subclass (instantiated with no options), an instance or a registered name
    (default: the scenario's); ``options`` go to :func:`tiltalloc.simulate` (``duration``,
    ``dt``, ``every``, ...).
    """
    # deferred: numba, as above
    from tiltalloc.alloc.allocators import Allocator
    from tiltalloc.alloc.simulator import simulate

    def run(scenario=None, allocator=None, overrides=None, **options):
        if isinstance(allocator, type) and issubclass(allocator, Allocator):
            allocator = allocator()
        return simulate(tiltalloc_scenario if scenario is None else scenario, allocator,
                        overrides=overrides, **options)

    return run
