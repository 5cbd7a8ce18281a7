"""The built-in allocators through the conformance battery (issue 14).

The battery of :mod:`tiltalloc.testing` is the shared stability test of every method: each
runs it with the properties its class claims (``honours_limits``, ``holds_split``).  The
external backend runs in the Python loop, so it gets fewer random starts.
"""

import pytest

from tiltalloc.testing import conformance

TestPinv = conformance("pinv")
TestWeightedPinv = conformance("wpinv")
TestRpi = conformance("rpi")
TestNullSpace = conformance("nullspace")
TestQP = conformance("qp")
TestGait = conformance("gait")
# slow: the external backend steps in the Python loop (its battery took ~150 s under load)
TestQPDaqp = pytest.mark.slow(conformance("qp-daqp", starts=2))
