"""The conformance battery: :class:`Conformance`, the pytest test class of every check,
and :func:`conformance`, which makes one for an allocator."""

from __future__ import annotations

import re
from typing import Any

from tiltalloc.alloc import load_scenario

from .assertions import (
    assert_allocates_finite,
    assert_allocates_within_bounds,
    assert_converges_from,
    assert_holds_split,
    assert_no_nonfinite,
    assert_respects_limits,
    assert_tracks,
)
from .problems import degenerate_problems, ellipse_scenario, random_problems
from .targets import Target, resolve_allocator, run
from .thresholds import (
    CIRCLE_SCENARIOS,
    DEGENERATE_CASES,
    GENERAL_SHAPES,
    LIMIT_OVERRIDES,
    MASS_MISMATCH,
    MISMATCH_TOL,
    N_GENERAL_PROBLEMS,
    SPLIT_LOOPS,
    STARTS,
)

__all__ = ["Conformance", "conformance"]


class Conformance:
    """The conformance battery as a pytest test class; use :func:`conformance` to make one.

    A subclass sets ``target`` (what :func:`resolve_allocator` returns) and the number of
    random ``starts``; every ``test_*`` method is one check, parametrised over the loops
    the method applies to by :meth:`pytest_generate_tests`.
    """

    __test__ = False  # the base is no test; its subclasses are (see __init_subclass__)
    target: Target | None = None
    starts: int = STARTS
    seed: int = 0

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if "__test__" not in cls.__dict__:
            cls.__test__ = True
        cls._runs = {}

    # parametrisation: which loops (and cases) each check runs on
    def pytest_generate_tests(self, metafunc):
        target = type(self).target
        if target is None or "loop" not in metafunc.fixturenames:
            return
        name = metafunc.function.__name__
        loops = [lp for lp in ("fl3", "gait", "fl4") if lp in target.loops]
        if name == "test_holds_split":
            loops = [lp for lp in loops if lp in SPLIT_LOOPS]
        if "case" in metafunc.fixturenames:
            metafunc.parametrize(("loop", "case"), [(lp, c) for lp in loops
                                                    for c in DEGENERATE_CASES],
                                 ids=[f"{lp}-{c}" for lp in loops for c in DEGENERATE_CASES])
        elif "sign" in metafunc.fixturenames:
            metafunc.parametrize(("loop", "sign"), [(lp, s) for lp in loops for s in (1, -1)],
                                 ids=[f"{lp}-mass{'+' if s > 0 else '-'}"
                                      f"{100 * MASS_MISMATCH:g}%" for lp in loops
                                      for s in (1, -1)])
        else:
            metafunc.parametrize("loop", loops)

    # shared runs (the same run serves several checks)
    def _run(self, scenario, overrides: dict[str, Any] | None = None):
        key = (getattr(scenario, "name", scenario),
               tuple(sorted((overrides or {}).items(), key=str)))
        runs = type(self)._runs
        if key not in runs:
            runs[key] = run(scenario, type(self).target.make(scenario), overrides)
        return runs[key]

    def _claim(self, what: str) -> None:
        import pytest  # a test extra, not a dependency: only a running battery needs it

        t = type(self).target
        if not getattr(t, what):
            pytest.skip(f"{t.label} does not claim {what} (set {what} = True on the class "
                        "to have it checked)")

    # -- tracking ----------------------------------------------------------------------
    def test_tracks_circle(self, loop):
        res = self._run(CIRCLE_SCENARIOS[loop])
        assert_no_nonfinite(res)
        assert_tracks(res)

    def test_tracks_ellipse(self, loop):
        res = self._run(ellipse_scenario(loop))
        assert_no_nonfinite(res)
        assert_tracks(res)

    def test_converges_from_random_starts(self, loop):
        cls = type(self)
        assert_converges_from(CIRCLE_SCENARIOS[loop], cls.target, cls.starts, cls.seed)

    def test_tracks_under_mass_mismatch(self, loop, sign):
        mass = float(load_scenario(CIRCLE_SCENARIOS[loop]).get("vehicle.mass"))
        plant = mass * (1.0 + sign * MASS_MISMATCH)
        res = self._run(CIRCLE_SCENARIOS[loop], {"plant.mass": plant})
        assert_no_nonfinite(res)
        assert_tracks(res, tol=MISMATCH_TOL)

    # -- finite output -----------------------------------------------------------------
    # (a method that claims ``any_shape`` gets the GENERAL_SHAPES' problems too, in its
    # first loop's items)
    def _general(self, loop) -> tuple[tuple[int, int], ...]:
        t = type(self).target
        return GENERAL_SHAPES if t.any_shape and loop == t.loops[0] else ()

    def test_finite_on_random_problems(self, loop):
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        assert_allocates_finite(alloc, random_problems(loop, seed=1))
        assert_allocates_finite(alloc, random_problems(loop, seed=2, bounded=False))
        for shape in self._general(loop):
            for seed, bounded in ((1, True), (2, False)):
                assert_allocates_finite(alloc, random_problems(
                    loop, N_GENERAL_PROBLEMS, seed, bounded, shape=shape))

    def test_finite_on_degenerate_problems(self, loop, case):
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        for shape in (None, *self._general(loop)):
            assert_allocates_finite(alloc, degenerate_problems(loop, case, shape),
                                    nonfinite_input=case.startswith("nonfinite"))

    # -- claims ------------------------------------------------------------------------
    def test_respects_bounds_on_random_problems(self, loop):
        self._claim("honours_limits")
        alloc = type(self).target.make(CIRCLE_SCENARIOS[loop])
        assert_allocates_within_bounds(alloc, random_problems(loop, seed=3))
        for shape in self._general(loop):
            assert_allocates_within_bounds(alloc, random_problems(
                loop, N_GENERAL_PROBLEMS, 3, shape=shape))

    def test_respects_limits_in_loop(self, loop):
        self._claim("honours_limits")
        res = self._run(CIRCLE_SCENARIOS[loop], LIMIT_OVERRIDES[loop])
        assert_respects_limits(res)

    def test_holds_split(self, loop):
        self._claim("holds_split")
        res = self._run(CIRCLE_SCENARIOS[loop])
        assert_holds_split(res)


def conformance(allocator, *, options: dict[str, Any] | None = None, starts: int = STARTS,
                seed: int = 0, name: str | None = None) -> type:
    """The conformance battery for one allocator, as a pytest test class.

    Assign it at module level in a test file, where pytest collects it::

        TestMyAllocator = conformance(MyAllocator)

    Parameters
    ----------
    allocator : Allocator subclass, instance or registered name
    options : dict, optional
        Keyword options for the class (or name) when an instance is made.
    starts, seed : int
        Random starts per loop, and their seed.
    name : str, optional
        The class's ``__name__`` (default ``TestConformance_<label>``).

    Returns
    -------
    type
        A subclass of :class:`Conformance`: one test item per check and loop.
    """
    target = resolve_allocator(allocator, options)
    label = re.sub(r"\W", "_", target.label)
    cls = type(name or f"TestConformance_{label}", (Conformance,),
               {"target": target, "starts": int(starts), "seed": int(seed),
                "__module__": __name__,
                "__doc__": f"The conformance battery on {target.label} (claims: honours_limits="
                           f"{target.honours_limits}, holds_split={target.holds_split})."})
    return cls
