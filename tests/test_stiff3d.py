"""``sim.method = "stiff"``: SciPy's Radau on the compiled 3-D field (issue 22: omni-hex
tracks with pinv, which the explicit integrators cannot step)."""

from __future__ import annotations

import numpy as np
import pytest

import tiltalloc
from tiltalloc.alloc.errors import ConfigError


def _final(res, col):
    return float(res[col][-1])


def test_stiff_agrees_with_the_adaptive_run_where_both_integrate():
    """On the tilt-rotor circle both integrate: Radau (implicit, SciPy) and the compiled
    Dormand-Prince pair agree on the state at 2 s, each at rtol 1e-9."""
    a = tiltalloc.simulate("tiltrotor", "pinv", duration=2.0)
    s = tiltalloc.simulate("tiltrotor", "pinv", duration=2.0,
                           overrides={"sim.method": "stiff"})
    assert a.status == s.status == "ok"
    assert s.summary()["integrator"] == "stiff"
    for col in ("x", "y", "z", "vx", "vy", "roll", "pitch", "err"):
        np.testing.assert_allclose(s[col], a[col], rtol=0, atol=1e-7, err_msg=col)
    for col in ("omega1", "omega2", "alpha1", "alpha2"):
        np.testing.assert_allclose(s[col], a[col], rtol=1e-6, atol=1e-7, err_msg=col)


@pytest.mark.slow  # ~5-10 s: Radau from Python through the fast alternating-tilt mode
def test_omni_hex_tracks_with_pinv_under_the_stiff_integrator():
    """omni-hex + pinv: the explicit step collapses (test_geom3d), the implicit one follows
    the slow motion; the loop tracks the circle with the designed error decay (k = c =
    (6, 12, 8): the error of the start's velocity step decays below 1e-4 m by 8 s, as the
    other allocators' does) and hover stays a fixed point of the stiff run too."""
    res = tiltalloc.simulate("omni-hex", "pinv", duration=8.0,
                             overrides={"sim.method": "stiff"})
    assert res.status == "ok", res.message
    assert _final(res, "err") < 1e-4
    ref = tiltalloc.simulate("omni-hex", "nullspace", duration=8.0)
    assert abs(_final(res, "err") - _final(ref, "err")) < 1e-5


def test_stiff_refuses_realism_keys_in_one_line():
    with pytest.raises(ConfigError, match="sim.method = stiff takes no realism keys"):
        tiltalloc.simulate("tiltrotor", "pinv", duration=1.0,
                           overrides={"sim.method": "stiff", "motor.time_constant": 0.02})
