"""The comparison table: numbers recomputed from the result arrays, verdicts, bad input."""

import json
import math

import numpy as np
import pytest

from tiltalloc.analysis import compare as C
from tiltalloc.analysis import metrics as M
from tiltalloc.cli import main

# the module-scoped fixture `fl3_300` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_compare")


@pytest.fixture(scope="module")
def fl3_300():
    """pinv vs nullspace on fl3 for 300 s, in the process pool, keeping every row."""
    return C.compare("fl3", ["pinv", "nullspace"], duration=300.0, workers=2,
                     keep=10**9, timing_samples=20)


def test_table_filled_from_results(fl3_300):
    cmp = fl3_300
    assert [r.allocator for r in cmp.rows] == ["pinv", "nullspace"]
    theta = math.pi / 6
    for r in cmp.rows:
        res = cmp.results[r.allocator]
        t, err = res["t"], res["err"]
        assert t[-1] == pytest.approx(300.0)
        tail = t >= min(M.TRANSIENT_TIME, M.TRANSIENT_FRACTION * 300.0)
        assert r.rms_error == pytest.approx(np.sqrt(np.mean(err[tail] ** 2)), rel=1e-12)
        assert r.max_error == pytest.approx(err.max())
        assert r.final_error == pytest.approx(err[-1])
        q1, q2 = res["omega1"] ** 2, res["omega2"] ** 2
        assert r.final_dq == pytest.approx(abs(q1[-1] - q2[-1]))
        split = np.arctan2(np.sin(theta) * (q1[-1] - q2[-1]), np.cos(theta) * (q1[-1] + q2[-1]))
        assert r.final_split == pytest.approx(split, abs=1e-12)
        assert r.min_omega == pytest.approx(min(res["omega1"].min(), res["omega2"].min()))
        effort = np.trapezoid(q1 + q2, t) / (t[-1] - t[0])
        assert r.mean_effort == pytest.approx(effort, rel=1e-12)
        assert r.alloc_median_us > 0 and r.alloc_worst_us >= r.alloc_median_us
        assert r.steps_per_second > 0 and r.status == "ok"
    pinv, ns = cmp.rows
    # the verdicts follow from the numbers: pinv's split has left the symmetric state
    assert abs(pinv.final_split) > M.DRIFT_ANGLE and pinv.verdict == "drifts"
    assert abs(ns.final_split) < 1e-6 and ns.verdict == "tracks"
    assert pinv.final_error < M.DIVERGE_ERROR and ns.time_at_limit == 0.0
    text = cmp.table()
    lines = text.splitlines()
    row = next(ln for ln in lines if ln.startswith("pinv "))
    assert row.split()[-1] == "drifts" and f"{pinv.rms_error:.3g}" in row
    assert next(ln for ln in lines if ln.startswith("nullspace ")).split()[-1] == "tracks"
    for group in ("tracking", "drift", "limits", "effort", "numerics", "verdict"):
        assert group in text
    d = cmp.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["thresholds"]["DRIFT_ANGLE"] == M.DRIFT_ANGLE


def _metrics(**kw):
    base = dict(scenario="fl3", allocator="x", duration=100.0, final_error=1e-6,
                min_tail_error=1e-6, tail_start=10.0, tail_start_error=1.0,
                time_at_limit=0.0, final_split=0.0, split_rate=0.0)
    base.update(kw)
    return M.RunMetrics(**base)


@pytest.mark.parametrize("kw, want", [
    ({}, "tracks"),
    ({"status": "singular", "stop_time": 3.0}, "diverges"),
    ({"final_error": 2 * M.DIVERGE_ERROR, "min_tail_error": 1.0}, "diverges"),
    # a short run still inside its transient: large but falling error is not divergence
    ({"final_error": 5.0, "min_tail_error": 5.0, "tail_start_error": 15.0}, "tracks"),
    ({"final_error": 0.5, "min_tail_error": 1e-4}, "diverges"),      # grows in the tail
    ({"final_error": 0.5 * M.GROWTH_FLOOR, "min_tail_error": 1e-9}, "tracks"),  # noise
    ({"time_at_limit": M.SATURATE_FRACTION * 100.0}, "saturates"),
    ({"final_split": 2 * M.DRIFT_ANGLE}, "drifts"),
    ({"split_rate": -2 * M.DRIFT_RATE}, "drifts"),
    ({"error": "boom"}, "failed"),
])
def test_verdict_rules(kw, want):
    assert M.verdict(_metrics(**kw))[0] == want


def test_unknown_allocator_exits_2_listing_available(capsys):
    assert main(["compare", "fl3", "--allocators", "pinv,nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "available" in err[0]
    for name in ("pinv", "nullspace", "gait"):
        assert name in err[0]


def test_allocator_not_for_loop_exits_2(capsys):
    assert main(["compare", "gait", "--allocators", "pinv,nullspace"]) == 2
    assert "nullspace" in capsys.readouterr().err


def test_unwritable_json_fails_before_running(monkeypatch, capsys, tmp_path):
    def boom(*a, **k):
        raise AssertionError("simulated although the output path is bad")

    monkeypatch.setattr(C, "run_many", boom)
    bad = tmp_path / "missing" / "out.json"
    assert main(["compare", "fl3", "--allocators", "pinv", "--json", str(bad)]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_failing_allocator_is_a_row(monkeypatch, capsys, tmp_path):
    from tiltalloc.alloc.allocators import base
    from tiltalloc.alloc.allocators.base import Allocator

    class Boom(Allocator):
        name = "boom"
        description = "raises"

        def allocate(self, problem):
            raise RuntimeError("kaput")

    monkeypatch.setitem(base._REGISTRY, "boom", base.Registration("boom", Boom, "raises"))
    out = tmp_path / "cmp.json"
    rc = main(["compare", "gait", "--allocators", "pinv,boom", "--duration", "5",
               "--json", str(out), "--no-progress"])
    assert rc == 1
    cap = capsys.readouterr()
    assert "kaput" in cap.out and "boom" in cap.err
    rows = {r["allocator"]: r for r in json.loads(out.read_text())["rows"]}
    assert rows["boom"]["verdict"] == "failed" and "kaput" in rows["boom"]["error"]
    assert rows["pinv"]["verdict"] in M.VERDICTS and rows["pinv"]["final_error"] < 1.0
    # gait plan: a propeller is clipped at the start, long enough to count
    assert rows["pinv"]["time_at_limit"] >= M.SATURATE_FRACTION * 5
    assert rows["pinv"]["verdict"] == "saturates"
