"""Stability checks for an allocator: assertion helpers and the conformance battery.

The helpers take a :class:`~tiltalloc.SimulationResult` (or run one) and raise an
``AssertionError`` whose message gives the numbers -- what was measured, the bound, and
when -- so that a failing test says what broke::

    from tiltalloc.testing import assert_tracks, assert_respects_limits
    res = tiltalloc.simulate("fl3", MyAllocator(), duration=25.0)
    assert_tracks(res, tol=1e-3, after=20.0)

The **conformance battery** is the same set of checks that guards the built-in methods.
In a test file::

    from tiltalloc.testing import conformance
    TestMyAllocator = conformance(MyAllocator)      # collected by pytest: one item per check

or from the command line, with the pytest plugin that installing tiltalloc brings::

    pytest --tiltalloc-allocator=mypackage.mymodule:MyAllocator

Its checks (each its own test item, named after the property it checks):

================================================  ==========================================
item                                              property
================================================  ==========================================
``test_tracks_circle[LOOP]``                      every loop the method applies to tracks the
                                                  circle: error <= ``TRACK_TOL`` after
                                                  ``TRACK_AFTER`` in a ``DURATION`` run
``test_tracks_ellipse[LOOP]``                     the same on the ellipse of the built-in
                                                  scenario ``ellipse``
``test_finite_on_random_problems[LOOP]``          ``allocate()`` on random problems of the
                                                  loop's shape: finite ``u`` of the right
                                                  shape and a valid status
``test_finite_on_degenerate_problems[LOOP-CASE]`` ``allocate()`` on a singular ``B``, a
                                                  non-finite ``nu`` or ``B``, an empty box:
                                                  finite ``u``; non-finite input gives
                                                  ``FALLBACK``, ``SINGULAR`` or ``NONFINITE``
``test_respects_bounds_on_random_problems[LOOP]`` (``honours_limits``) ``lo <= u <= hi`` on
                                                  random bounded problems
``test_respects_limits_in_loop[LOOP]``            (``honours_limits``) omega limits and the
                                                  rate caps in a run where they are active
                                                  (``LIMIT_OVERRIDES``)
``test_holds_split[LOOP]``                        (``holds_split``) the thrust split stays
                                                  within ``SPLIT_MAX_ANGLE`` after
                                                  ``TRACK_AFTER`` (loops with a null space)
``test_converges_from_random_starts[LOOP]``       tracks from ``STARTS`` random starts in the
                                                  neighbourhood ``START_POSITION``,
                                                  ``START_VELOCITY``
``test_tracks_under_mass_mismatch[LOOP-SIGN]``    stays within ``MISMATCH_TOL`` of the
                                                  path when the plant's mass is 10 % off
                                                  the controller's (a steady offset of the
                                                  loop's own; needs the key ``plant.mass``)
================================================  ==========================================

A method declares the properties it claims with class attributes of
:class:`~tiltalloc.Allocator` (``honours_limits``, ``holds_split``); the battery checks
exactly those and reports the others as skipped.  A method that claims ``any_shape`` (every
built-in and library method does) also gets the random and degenerate problems of
:data:`GENERAL_SHAPES` (4 x 6, 6 x 8) in the three ``allocate()`` checks of its first loop.
The battery calls ``allocate()`` directly on its own problems as well as inside the loop, so
a method whose raw output is non-finite fails even though the loop would turn that output
into a stop.

The neighbourhood of the random starts, ``|dp| <= 1 m`` and ``|dv| <= 0.5 m/s`` around each
scenario's initial position and velocity (uniform in each disc), is where the built-in
``pinv`` converges from every start in all three loops: on a grid of 24 x 24 directions on
its boundary FL3 + ``pinv`` keeps both propellers above 11 rad/s; the first starts from
which it loses the circle lie at ``|dv|`` = 0.75 m/s (a propeller speed crosses zero).
``tests/test_testing.py`` checks both on a grid of directions.
"""

from __future__ import annotations

from .assertions import (
    assert_allocates_finite,
    assert_allocates_within_bounds,
    assert_certified,
    assert_converges_from,
    assert_holds_split,
    assert_no_nonfinite,
    assert_respects_limits,
    assert_tracks,
)
from .battery import Conformance, conformance
from .problems import degenerate_problems, ellipse_scenario, random_problems, random_starts
from .targets import load_spec, resolve_allocator
from .thresholds import (
    DEGENERATE_CASES,
    DURATION,
    GENERAL_SHAPES,
    LIMIT_OVERRIDES,
    MASS_MISMATCH,
    MISMATCH_TOL,
    N_GENERAL_PROBLEMS,
    N_RANDOM_PROBLEMS,
    SPLIT_MAX_ANGLE,
    START_POSITION,
    START_VELOCITY,
    STARTS,
    TRACK_AFTER,
    TRACK_TOL,
)

__all__ = ["assert_tracks", "assert_respects_limits", "assert_holds_split",
           "assert_no_nonfinite", "assert_converges_from", "assert_certified",
           "assert_allocates_finite", "assert_allocates_within_bounds", "random_problems",
           "degenerate_problems", "random_starts", "conformance", "Conformance",
           "resolve_allocator", "load_spec", "ellipse_scenario", "DURATION", "TRACK_TOL",
           "TRACK_AFTER", "SPLIT_MAX_ANGLE", "START_POSITION", "START_VELOCITY", "STARTS",
           "LIMIT_OVERRIDES", "MASS_MISMATCH", "MISMATCH_TOL", "N_RANDOM_PROBLEMS",
           "GENERAL_SHAPES", "N_GENERAL_PROBLEMS", "DEGENERATE_CASES"]
