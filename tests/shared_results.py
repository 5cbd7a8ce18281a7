"""Expensive results that tests in several files check, computed once per test process.

Each is cached for the process (``functools.cache``); under xdist the tests sharing one carry
its ``xdist_group`` mark, so that they run on one worker (conftest schedules by group) and
the result is computed once in the whole run, not once per worker.
"""

from __future__ import annotations

import functools

__all__ = ["FL4_GAIT_SATURATION", "fl4_gait_saturation"]

#: the xdist group of the tests that read :func:`fl4_gait_saturation`
FL4_GAIT_SATURATION = "fl4-gait-saturation"


@functools.cache
def fl4_gait_saturation():
    """``saturation_analysis("fl4", "gait", n_samples=60, seed=0, n_directions=2)``: its 60
    sampled starts (the split-held test, test_analysis_saturation.py) and its verified
    certificate, 500 starts after the shrink (test_analysis_certificates.py).  The
    certificate took ~55 s of CPU; both tests computed it."""
    from tiltalloc.analysis.saturation import saturation_analysis

    return saturation_analysis("fl4", "gait", n_samples=60, seed=0, n_directions=2)
