"""The paper's experiments (sections 4-6) reproduced with the default scenarios."""

import numpy as np

from tiltalloc.alloc import simulate


def _after(res, t0):
    return res["t"] >= t0


def test_fl3_pinv_10s_tracks():
    res = simulate("fl3", "pinv", duration=10.0)
    e = res["err"]
    t = res["t"]
    assert np.all(np.diff(e[t >= 5.0]) < 0)  # decreasing after the transient (Fig. 8)
    assert e[-1] < 0.2 and e[-1] < 0.05 * e.max()


def test_fl3_pinv_2000s_state_drift():
    res = simulate("fl3", "pinv", duration=2000.0, every=100)
    late = _after(res, 100.0)
    assert res["err"][late].max() < 1e-5  # tracking is kept ...
    q1, q2 = res.q1[late], res.q2[late]
    idx = np.searchsorted(res["t"][late], np.arange(100.0, 2001.0, 100.0))
    idx = idx[idx < len(q1)]
    # ... while omega1^2 and omega2^2 move apart steadily in opposite directions (Fig. 14)
    assert np.all(np.diff(q1[idx]) > 0) and np.all(np.diff(q2[idx]) < 0)
    ratio = abs(q1[-1] - q2[-1]) / (q1[-1] + q2[-1])
    assert ratio > 0.8


def test_gait_plan_clips_early_then_equal_thrusts():
    res = simulate("gait", "pinv", duration=10.0)
    s = res.summary()
    assert s["first_limit_time"] is not None and s["first_limit_time"] < 1.0
    t = res["t"]
    early = t < 1.0
    assert np.any(np.minimum(res["q1_cmd"], res["q2_cmd"])[early] < 0)  # commanded < 0, clipped
    assert np.all(res.q1 >= 0) and np.all(res.q2 >= 0)
    assert s["final_split_ratio"] < 0.01 and s["final_error"] < 0.05


def test_fl4_clamp_keeps_tracking_clip_diverges():
    clamp = simulate("fl4", "pinv", duration=4000.0, every=50,
                     overrides=["plant.saturation=clamp"])
    clip = simulate("fl4", "pinv", duration=4000.0, every=50, overrides=["plant.saturation=clip"])
    # the drift carries one propeller to zero in both
    assert min(clamp["omega1"].min(), clamp["omega2"].min()) <= 1e-9
    assert min(clip["omega1"].min(), clip["omega2"].min()) < 0
    assert clamp["err"][_after(clamp, 50.0)].max() < 1e-3
    assert clip["err"][-1] > 1.0 and clip["err"][_after(clip, 50.0)].max() > 1.0
