"""The ode3 simulator: order of accuracy, agreement with SciPy, both driver paths, records."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.alloc import AllocationResult, Allocator, load_scenario, simulate
from tiltalloc.alloc.allocators import make_allocator
from tiltalloc.alloc.simulator import COMMON_COLUMNS, ClosedLoop


def _closed_loop(sc, name="pinv"):
    """The closed-loop vector field f(t, s), controller evaluated continuously."""
    cl = ClosedLoop(sc, make_allocator(name, loop=sc.loop.name))

    def f(t, s):
        return cl.field(t, np.array(s, dtype=float))

    return f


@pytest.fixture(scope="module")
def scipy_fl3():
    sc = load_scenario("fl3")
    sol = solve_ivp(_closed_loop(sc), (0.0, 10.0), sc.initial_state(), method="DOP853",
                    rtol=1e-10, atol=1e-10, dense_output=True)
    assert sol.success
    return sol


def test_ode3_agrees_with_scipy_over_10s(scipy_fl3):
    res = simulate("fl3", "pinv", duration=10.0)
    ref = scipy_fl3.sol(res["t"])
    cols = ("x", "y", "vx", "vy", "omega1", "omega2", "alpha")
    for i, c in enumerate(cols):
        scale = 1.0 + np.max(np.abs(ref[i]))
        assert np.max(np.abs(res[c] - ref[i])) / scale < 5e-4, c  # ode3 at dt = 0.01


def test_ode3_is_third_order():
    sc = load_scenario("fl3")
    sol = solve_ivp(_closed_loop(sc), (0.0, 10.0), sc.initial_state(), method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=True)
    cols = ("x", "y", "vx", "vy", "omega1", "omega2", "alpha")
    errs = []
    for dt in (0.01, 0.005, 0.0025):
        res = simulate("fl3", "pinv", duration=10.0, dt=dt)
        ref = sol.sol(res["t"])
        errs.append(max(np.max(np.abs(res[c] - ref[i])) / (1 + np.max(np.abs(ref[i])))
                        for i, c in enumerate(cols)))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for r in ratios:  # halving dt divides the error by about 2^3
        assert 6.0 < r < 11.0, (errs, ratios)


class NumpyPinv(Allocator):
    """A user's allocator in plain Python: numpy's pseudo-inverse."""

    def allocate(self, problem):
        return AllocationResult(np.linalg.pinv(problem.B) @ problem.nu, 0)


@pytest.mark.parametrize("scenario", ["fl3", "gait", "fl4"])
def test_python_allocator_runs_in_the_same_loop(scenario):
    compiled = simulate(scenario, "pinv", duration=2.0)
    py = simulate(scenario, NumpyPinv(), duration=2.0)
    assert not py.compiled and compiled.compiled
    np.testing.assert_allclose(py.data[:, :11], compiled.data[:, :11], rtol=1e-7, atol=1e-7)


def test_records_columns_decimation_and_sampled_mode():
    res = simulate("fl3", "pinv", duration=10.0, every=10)
    assert res.columns[:11] == COMMON_COLUMNS
    assert res.columns[11:] == ("domega1", "domega2", "dalpha", "split", "status")
    assert len(res.data) == 101 and res["t"][-1] == pytest.approx(10.0)
    err = np.hypot(res["x_ref"] - res["x"], res["y_ref"] - res["y"])
    np.testing.assert_allclose(res["err"], err)
    held = simulate("fl3", "pinv", duration=10.0, every=10, sampled=True)
    d = np.abs(held["x"] - res["x"]).max()
    assert 0 < d < 0.05  # holding the controller over a step changes the solution, slightly


def test_singular_start_stops_and_keeps_rows():
    res = simulate("fl3", "pinv", overrides=["initial.omega=0,0"])
    assert res.status == "singular" and res.stop_time == 0.0
    assert len(res.data) == 1 and np.all(np.isfinite(res.data))
    assert "t = 0 s" in res.message and "singular" in res.message
