"""Stability checks for my_allocator.py: the fixtures, the helpers and the whole battery.

Run with ``python -m pytest`` in this folder (the plugin comes with tiltalloc), or run the
battery alone from the command line: ``pytest --tiltalloc-allocator=my_allocator:held-rpi``.
"""

import pytest
from my_allocator import HeldSplitRedistributed

from tiltalloc.testing import (
    assert_holds_split,
    assert_no_nonfinite,
    assert_respects_limits,
    assert_tracks,
    conformance,
)

# the whole battery: one test item per check and loop
TestHeldSplitRedistributed = conformance(HeldSplitRedistributed)


@pytest.mark.parametrize("tiltalloc_scenario", ["fl3", "fl4"], indirect=True)
def test_tracks_and_holds_the_split(tiltalloc_scenario, tiltalloc_run):
    res = tiltalloc_run(allocator=HeldSplitRedistributed, duration=30.0)
    assert_no_nonfinite(res)
    assert_tracks(res, tol=1e-3, after=20.0)
    assert_holds_split(res, max_angle=1e-3, after=20.0)


def test_keeps_omega_above_its_minimum(tiltalloc_run):
    res = tiltalloc_run("fl3", HeldSplitRedistributed, {"limits.omega_min": 40.0},
                        duration=30.0)
    assert_respects_limits(res)
    assert min(res["omega1"].min(), res["omega2"].min()) >= 40.0 * (1 - 1e-6)
