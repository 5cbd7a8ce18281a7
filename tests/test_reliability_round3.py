"""Reliability, round three (issue 25): honest statuses, one-line errors where a traceback
was, strict inputs, and ceilings before any run.  Each test names the behaviour; its
docstring names the campaign's defect id.  (The sweep directory's ownership is in
test_sweep_owner.py.)"""

import math

import numpy as np
import pytest

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.errors import ConfigError


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "Traceback" not in err
    return lines[0]


# -- honest statuses ------------------------------------------------------------------------

def _routh_hurwitz_3(k1: float, k2: float, k3: float) -> bool:
    """s^3 + k1 s^2 + k2 s + k3 is Hurwitz iff all k > 0 and k1 k2 > k3 (by hand, not
    np.roots)."""
    return k1 > 0 and k2 > 0 and k3 > 0 and k1 * k2 > k3


@pytest.mark.parametrize("gains", [(-1, 3, 1), (1, 1, 5), (3, 3, 0), (1, 1, 1.1),
                                   (1, 1, 0.9), (3, 3, 1), (0.5, 4, 1.9)])
def test_gains_that_are_not_hurwitz_are_bad_input(gains):
    """Issue 25, D20 (gains whose error polynomial is not Hurwitz)."""
    text = ",".join(str(g) for g in gains)
    if _routh_hurwitz_3(*gains):
        load_scenario("fl3", [f"controller.gains={text}"])
    else:
        with pytest.raises(ConfigError, match="controller.gains"):
            load_scenario("fl3", [f"controller.gains={text}"])


@pytest.mark.parametrize("gains", ["-1,3,1", "1,1,5"])
def test_unstable_gains_exit_2_before_any_run(run_cli, gains):
    """Issue 25, D20: `simulate fl3 --set controller.gains=-1,3,1` reported ok."""
    rc, out, err = run_cli("simulate", "fl3", "--set", f"controller.gains={gains}",
                           "--allocator", "qp", "--duration", "20", "--no-progress")
    assert rc == 2 and out == ""
    assert "controller.gains" in _one_line(err) and "Hurwitz" in err


@pytest.mark.parametrize("sets", [["vehicle.mass=1e-12"], ["reference.speed=1000"],
                                  ["noise.omega=1e6"]])
def test_a_plainly_diverged_run_is_not_ok(run_cli, sets):
    """Issue 25, D20: runs whose error reached 1e8-1e13 m on the 10-m circle reported ok and
    exited 0.  The status is diverged, the verdict diverges and says so, exit 1."""
    from tiltalloc.analysis.metrics import compute_metrics, verdict

    res = simulate("fl3", "pinv", overrides=sets)
    # the bound, independently: 100 x the larger of the path's extent from its start (the
    # circle's diameter, 20 m) and the error at the start (0 here), at least 100 m
    assert np.max(res["err"]) > 100 * 20.0  # the run plainly diverged ...
    assert res.status == "diverged" and not res.ok  # ... and says so
    first = float(res["t"][np.argmax(res["err"] > 2000.0)])
    assert res.stop_time == pytest.approx(first)
    assert "diverged" in res.message and "2e+03 m" in res.message
    v, why = verdict(compute_metrics(res))
    assert v == "diverges" and "diverged" in why
    args = [a for s in sets for a in ("--set", s)]
    rc, out, err = run_cli("simulate", "fl3", *args, "--no-progress")
    assert rc == 1
    assert "fl3 + pinv: diverged" in out
    assert "diverged" in _one_line(err)


@pytest.mark.parametrize("name", ["fl3", "gait", "fl4", "ellipse", "fl3-fault", "fl3-real"])
def test_the_built_in_scenarios_do_not_count_as_diverged(name):
    """Issue 25, D20: the bound leaves every built-in scenario's transient alone."""
    res = simulate(name)
    assert res.status == "ok", res.message


def test_a_singular_stop_says_near_zero_speed_only_where_it_is():
    """Issue 25, D20: "both propellers near zero speed?" was printed where they ran at
    1e5-1e7 rad/s."""
    res = simulate("fl4", "pinv", overrides={"reference.speed": 1000.0}, duration=1.0)
    assert res.status == "singular"
    w = res.data[-1, [res.columns.index("omega1"), res.columns.index("omega2")]]
    assert np.all(np.abs(w) > 1e3)
    assert "near zero speed" not in res.message and "omega = (" in res.message
    res = simulate("fl3", "pinv", overrides={"initial.omega": [0.0, 0.0]}, duration=1.0)
    assert res.status == "singular" and "both propellers near zero speed" in res.message


@pytest.mark.parametrize("make, what", [
    (lambda u: u + 1e-3j, "complex"),
    (lambda u: u.astype(complex), "complex"),
    (lambda u: [str(x) for x in u], "dtype"),
])
def test_a_user_allocator_returning_complex_u_is_a_fallback(make, what):
    """Issue 25, D19: a complex u counted as ok, its imaginary part dropped."""
    from tiltalloc.alloc.allocators import AllocationResult, Allocator

    class Complex(Allocator):
        name = "complex-u"

        def allocate(self, p):
            return AllocationResult(make(np.linalg.pinv(p.B) @ p.nu), 0)

    res = simulate("fl3", Complex(), duration=0.05)
    s = res.summary()
    assert s["fallbacks"] == s["allocations"] > 0
    assert "complex-u" in res.message and what in res.message
    assert math.isfinite(s["final_error"])
