"""The allocator registry: names taken once, wrong arguments refused, backends imported on
demand (issues 8 and 12)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltalloc.alloc import ConfigError, UnknownAllocatorError, simulate
from tiltalloc.alloc.allocators import (
    ALL_LOOPS,
    OK,
    AllocationResult,
    Allocator,
    available_allocators,
    describe_allocators,
    make_allocator,
    register,
    registrations,
    unregister,
)
from tiltalloc.alloc.allocators.builtin import QPSOLVERS_MODULES, Pinv

ROOT = Path(__file__).resolve().parents[1]

#: never imported by listing or by a run with a built-in method
HEAVY = ("cvxpy", "osqp", "qpsolvers", "control", "matplotlib")
#: numba imports ``scipy`` and ``scipy.linalg`` itself (a BLAS check); none of these
SCIPY_PARTS = ("scipy.sparse", "scipy.stats", "scipy.optimize", "scipy.integrate",
               "scipy.signal", "scipy.interpolate")


def _fresh(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line last."""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


_PROBE = """
import json, sys
from tiltalloc.cli import main
rc = main({argv!r})
mods = sorted(m for m in sys.modules
              if m.split('.')[0] in {heavy!r} or m.startswith({scipy!r}))
print(json.dumps({{"rc": rc, "modules": mods}}))
"""


class Mine(Allocator):
    description = "test method"

    def allocate(self, problem):
        return AllocationResult(np.zeros(problem.n), OK)


@pytest.fixture
def scratch():
    """Names registered by a test, removed afterwards whatever happens."""
    names: list[str] = []
    yield names
    for n in names:
        if n in registrations():
            unregister(n)


# --- imports on demand ----------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["scenarios"],
                                  ["simulate", "fl3", "--duration", "1", "--no-progress"]],
                         ids=["scenarios", "simulate"])
def test_commands_import_no_backend_library(argv):
    out = _fresh(_PROBE.format(argv=argv, heavy=HEAVY, scipy=SCIPY_PARTS))
    assert out["rc"] == 0
    assert out["modules"] == []


def test_library_backend_is_imported_when_first_built():
    out = _fresh("""
import json, sys
from tiltalloc.alloc.allocators import available_allocators, describe_allocators, make_allocator
listed = "qp-osqp" in available_allocators() and "qp-osqp" in describe_allocators()
before = "osqp" in sys.modules
a = make_allocator("qp-osqp")
print(json.dumps({"listed": listed, "before": before, "after": "osqp" in sys.modules,
                  "qpsolvers": "qpsolvers" in sys.modules, "cvxpy": "cvxpy" in sys.modules,
                  "name": a.name}))
""")
    assert out == {"listed": True, "before": False, "after": True, "qpsolvers": False,
                   "cvxpy": False, "name": "qp-osqp"}


def test_public_names_of_alloc_resolve_and_errors_stay_light():
    out = _fresh("""
import json, sys
import tiltalloc.alloc.errors
light = "numba" not in sys.modules and "tiltalloc.alloc.simulator" not in sys.modules
import tiltalloc.alloc as A
names = {n: getattr(A, n).__module__ for n in A.__all__ if n != "__version__"}
print(json.dumps({"light": light, "names": names, "dir": sorted(set(A.__all__) - set(dir(A)))}))
""")
    assert out["light"]
    assert out["names"]["simulate"].startswith("tiltalloc.alloc.simulator")
    assert out["names"]["unregister"] == "tiltalloc.alloc.allocators.base"
    assert out["dir"] == []


def test_qpsolvers_table_matches_qpsolvers():
    """The static table lists exactly the backends qpsolvers itself loads (minus osqp)."""
    import qpsolvers

    listed = {n for n in available_allocators() if n.startswith("qp-")} - {"qp-osqp",
                                                                           "qp-cvxpy"}
    assert listed == {f"qp-{s}" for s in qpsolvers.available_solvers if s != "osqp"}
    assert set(qpsolvers.available_solvers) - {"osqp"} <= set(QPSOLVERS_MODULES)


def test_lazy_entries_describe_what_they_load():
    for name, entry in registrations().items():
        if not entry.available or not isinstance(entry.target, str):
            continue
        a = make_allocator(name)
        assert a.name == name
        assert a.description == entry.description == describe_allocators()[name]
        assert tuple(a.loops) == entry.loops


def test_uninstalled_library_is_not_listed(scratch):
    scratch.append("qp-absent")
    register("qp-absent", "needs a module that does not exist",
             target="tiltalloc_no_such_module:Thing", requires=("tiltalloc_no_such_module",))
    assert "qp-absent" not in available_allocators()
    assert "qp-absent" not in describe_allocators()
    with pytest.raises(UnknownAllocatorError, match="tiltalloc_no_such_module.*not installed"):
        make_allocator("qp-absent")
    # a name whose library is missing does not hold it
    register("qp-absent", target=Mine)
    assert make_allocator("qp-absent").name == "qp-absent"


def test_broken_import_string_is_a_config_error(scratch):
    scratch.append("broken")
    register("broken", "import string to nowhere", target="tiltalloc.alloc:NoSuchClass")
    assert "broken" in available_allocators()
    with pytest.raises(UnknownAllocatorError, match="could not be loaded.*NoSuchClass"):
        make_allocator("broken")


def test_loop_is_checked_before_importing(scratch):
    scratch.append("fl3-only")
    register("fl3-only", "lazy", target="tiltalloc_no_such_module:Thing", loops=("fl3",))
    assert "fl3-only" not in available_allocators("gait")
    with pytest.raises(ConfigError, match="does not apply to the gait loop"):
        make_allocator("fl3-only", loop="gait")


# --- register / unregister ---------------------------------------------------------------------

def test_register_refuses_an_existing_name():
    with pytest.raises(ConfigError, match="'pinv' is already registered.*replace=True"):
        register("pinv")  # refused at the call, before any class is given
    with pytest.raises(ConfigError, match="already registered"):
        register("qp", target=Mine)
    assert make_allocator("pinv").kernel_id is not None  # still the built-in
    assert type(make_allocator("pinv")) is Pinv


def test_register_replace_and_unregister(scratch):
    scratch.append("mine")
    register("mine")(Mine)
    assert "mine" in available_allocators()
    assert set(available_allocators("gait")) >= {"mine"}
    with pytest.raises(ConfigError, match="already registered"):
        register("mine")(Mine)

    class Other(Mine):
        description = "another"

    register("mine", replace=True)(Other)
    assert type(make_allocator("mine")) is Other
    assert describe_allocators()["mine"] == "another"
    unregister("mine")
    assert "mine" not in available_allocators()
    with pytest.raises(UnknownAllocatorError, match="cannot unregister 'mine'"):
        unregister("mine")


def test_builtin_can_be_replaced_and_restored():
    entry = registrations()["pinv"]
    try:
        register("pinv", "stand-in", replace=True)(Mine)
        assert type(make_allocator("pinv")) is Mine
    finally:
        unregister("pinv")
        register("pinv", entry.description, loops=entry.loops)(entry.target)
    assert type(make_allocator("pinv")) is Pinv
    assert registrations()["pinv"] == entry  # restored whole (its loops include fl3d)


def test_register_rejects_bad_names_and_targets():
    with pytest.raises(TypeError, match="non-empty str"):
        register("")
    with pytest.raises(TypeError, match="non-empty str"):
        register(3)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Allocator subclass, a factory or an import string"):
        register("not-callable")(42)
    with pytest.raises(ValueError, match="not an import string"):
        register("no-colon", target="tiltalloc.alloc.allocators.osqp_.OSQPAllocator")
    assert "not-callable" not in registrations() and "no-colon" not in registrations()


def test_factory_must_return_an_allocator(scratch):
    scratch.append("bad-factory")
    register("bad-factory", "returns a string")(lambda **o: "nope")
    with pytest.raises(TypeError, match="returned str, not an Allocator"):
        make_allocator("bad-factory")


def test_defaults_of_a_registration():
    e = registrations()["qp"]
    assert e.loops == ALL_LOOPS + ("fl3d",) and e.available and not e.library
    assert registrations()["nullspace"].loops == ("fl3", "fl4", "fl3d")
    assert registrations()["gait"].loops == ("fl3", "fl4", "fl3d")  # the 3-D gait (issue 22)


# --- wrong argument types -----------------------------------------------------------------------

@pytest.mark.parametrize("bad, what", [
    (123, "int 123"),
    (["qp"], "list ['qp']"),
    (Pinv, "the class Pinv: pass an instance, Pinv()"),
    (2.5, "float 2.5"),
])
def test_make_allocator_refuses_wrong_types(bad, what):
    with pytest.raises(TypeError) as info:
        make_allocator(bad)
    msg = str(info.value)
    assert "an allocator name (str) or an Allocator instance" in msg
    assert what in msg


@pytest.mark.parametrize("bad", [123, ["qp"], Pinv, True])
def test_simulate_refuses_wrong_allocator_types(bad):
    with pytest.raises(TypeError, match="allocator must be an allocator name"):
        simulate("fl3", bad, duration=0.1)


@pytest.mark.parametrize("bad", [123, Pinv])
def test_closed_loop_refuses_wrong_allocator_types(bad):
    from tiltalloc.alloc import ClosedLoop, load_scenario

    with pytest.raises(TypeError, match="allocator must be an allocator name"):
        ClosedLoop(load_scenario("fl3"), bad)


def test_simulate_still_takes_none_a_name_and_an_instance():
    ref = simulate("fl3", None, duration=0.5)
    assert ref.allocator == "pinv"
    by_name = simulate("fl3", "pinv", duration=0.5)
    by_instance = simulate("fl3", make_allocator("pinv"), duration=0.5)
    np.testing.assert_array_equal(by_name.data, ref.data)
    np.testing.assert_array_equal(by_instance.data, ref.data)
