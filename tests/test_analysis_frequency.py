"""The batched frequency response the circle criterion and the saturation analysis use,
against python-control's own evaluation (an independent implementation)."""

import control
import numpy as np
import pytest

from tiltalloc.analysis.circle import frequency_response


@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_matches_python_control_on_random_systems(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n)) - 2.0 * np.eye(n)
    S = control.ss(A, rng.normal(size=(n, 1)), rng.normal(size=(1, n)), rng.normal(size=(1, 1)))
    w = np.logspace(-3, 3, 400)
    ref = np.asarray(control.frequency_response(S, w).complex).reshape(-1)
    got = frequency_response(S, w)
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-10


def test_transfer_function_with_an_integrator_and_a_grid_point_on_a_pole():
    H = control.tf([1.0, 2.0], [1.0, 3.0, 3.0, 1.0, 0.0])  # a pole at 0 and a triple at -1
    w = np.logspace(-2, 2, 200)
    ref = np.asarray(control.frequency_response(H, w).complex).reshape(-1)
    assert np.max(np.abs(frequency_response(H, w) - ref) / np.abs(ref)) < 1e-10
    # jw on a pole (an undamped oscillator at 1 rad/s): no exception, python-control's value
    osc = control.tf([1.0], [1.0, 0.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):  # python-control's, at the pole
        got = frequency_response(osc, np.array([0.5, 1.0, 2.0]))
    assert got[0] == pytest.approx(1.0 / (1.0 - 0.25))
    assert got[2] == pytest.approx(1.0 / (1.0 - 4.0))
