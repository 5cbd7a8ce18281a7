"""The margins' periodic-system numerics against independent references (issue 23).

The stacked monodromy (sub-step exponents and SciPy's batched exponential) against SciPy's
adaptive stiff integrator on a time-varying linear system, including a stiff one that takes
the sub-stepped path; the batched exponential against the Taylor one, slice by slice.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tiltalloc.analysis.floquet_numerics import expm_stack, expm_taylor, ordered_product
from tiltalloc.analysis.floquet_orbitlin import OrbitLinearisation


def _periodic(n: int, stiff: float, seed: int):
    rng = np.random.default_rng(seed)
    A0 = rng.standard_normal((n, n)) * 0.5 - np.diag(np.linspace(0.5, stiff, n))
    A1 = rng.standard_normal((n, n)) * 0.5
    A2 = rng.standard_normal((n, n)) * 0.3
    T = 2.0 * math.pi
    return (lambda t: A0 + math.sin(t) * A1 + math.cos(2.0 * t) * A2), T


def _bare(T: float, steps: int = 40) -> OrbitLinearisation:
    """The monodromy's own state only: period, steps, a periodic (not autonomous) system."""
    lin = object.__new__(OrbitLinearisation)
    lin.T, lin.steps, lin.autonomous = T, steps, False
    return lin


@pytest.mark.parametrize("stiff", [2.0, 400.0])
def test_stacked_monodromy_matches_an_adaptive_stiff_integrator(stiff):
    """Phi(T) of x' = A(t) x: Magnus on the nodes (sub-stepped where h |A| > 1: the 400/s
    mode makes ~63 sub-steps a step) against Radau at rtol 1e-12, converging at the
    method's sixth order (40 -> 80 steps: the error / 64)."""
    n = 6
    A, T = _periodic(n, stiff, seed=3)
    sol = solve_ivp(lambda t, z: (A(t) @ z.reshape(n, n)).ravel(), (0.0, T),
                    np.eye(n).ravel(), method="Radau", rtol=1e-12, atol=1e-14)
    ref = sol.y[:, -1].reshape(n, n)
    scale = max(1.0, np.max(np.abs(ref)))
    err = {}
    for steps in (40, 80):
        lin = _bare(T, steps)
        M = lin.monodromy(np.array([A(t) for t in lin._nodes()]))
        err[steps] = np.max(np.abs(M - ref)) / scale
    assert err[40] < 1e-6
    assert err[80] < err[40] / 16.0
    lin = _bare(T)
    mu = np.abs(np.linalg.eigvals(lin.monodromy(np.array([A(t) for t in lin._nodes()]))))
    assert np.max(mu) == pytest.approx(np.max(np.abs(np.linalg.eigvals(ref))), rel=1e-6)


def test_a_non_finite_node_makes_the_monodromy_non_finite():
    """A NaN in the loop (an overflowed gain scan) is not a stable product."""
    A, T = _periodic(4, 2.0, seed=1)
    lin = _bare(T)
    mats = np.array([A(t) for t in lin._nodes()])
    mats[17, 0, 0] = np.nan
    assert not np.all(np.isfinite(lin.monodromy(mats)))


def test_batched_exponential_matches_taylor_slice_by_slice():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 9, 9)) * np.geomspace(1e-3, 30.0, 50)[:, None, None]
    X[7, 2, 3] = np.inf
    E = expm_stack(X)
    for k in range(len(X)):
        if k == 7:
            assert np.all(np.isnan(E[k]))
            continue
        ref = expm_taylor(X[k])
        assert np.max(np.abs(E[k] - ref)) < 1e-11 * max(1.0, np.max(np.abs(ref)))


def test_ordered_product_takes_the_latest_step_leftmost():
    rng = np.random.default_rng(2)
    E = rng.standard_normal((3, 4, 4))
    assert np.allclose(ordered_product(E), E[2] @ E[1] @ E[0])


def test_a_constant_system_with_rounded_nodes_is_one_exact_exponential_a_step():
    """The circle's rotating frame: the nodes of a step differ by the differencing's rounding
    only.  With a 0.1 ms lag (h |A| ~ 1e3) Magnus's commutators would blow that rounding up
    to an overflow; the step is exp(h A) of its middle node, so the period's product is
    the product of SciPy's exp(h A) at the middle nodes."""
    from scipy.linalg import expm

    rng = np.random.default_rng(5)
    n, k, tau = 4, 2, 1e-4
    Ap = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    Bp, Kp = rng.standard_normal((n, k)), rng.standard_normal((k, n))
    A = np.block([[Ap, Bp], [Kp / tau, -np.eye(k) / tau]])  # a plant, its lagged inputs
    T = 2.0 * math.pi
    lin = _bare(T)
    lin.autonomous = True
    mats = np.array([A * (1.0 + 1e-9 * rng.standard_normal(A.shape)) for _ in lin._nodes()])
    M = lin.monodromy(mats)
    ref = ordered_product(np.array([expm(T / 40 * m) for m in mats[1::3]]))
    assert np.all(np.isfinite(M))
    assert np.max(np.abs(M - ref)) < 1e-8 * max(1.0, np.max(np.abs(ref)))


def test_a_loop_too_stiff_to_integrate_stops_with_one_line(monkeypatch):
    """A stiff loop held DOP853 for an hour (omni-hex + pinv): past FIELD_EVALS field
    evaluations a period the analysis stops with a StiffLoop naming the scenario (here the
    budget is cut below what the tilt-rotor's orbit needs, ~1500)."""
    from tiltalloc.analysis import floquet as F

    monkeypatch.setattr(F, "FIELD_EVALS", 300)
    too_stiff = r"tiltrotor \+ pinv: the loop is too stiff .* not analysed"
    with pytest.raises(F.StiffLoop, match=too_stiff):
        F.floquet_analysis("tiltrotor", "pinv")
