"""The model pieces checked against independent constructions (paper eq. 3-5, 9-11, 21-27)."""

import math

import numpy as np
import pytest

from tiltalloc.alloc import CircleReference, Vehicle, load_scenario
from tiltalloc.alloc import loops as L
from tiltalloc.alloc.loops import dispatch as D


def test_reference_derivatives_match_finite_differences():
    ref = CircleReference(10.0, 10.0)
    t, h = 1.234, 1e-4
    d = ref.evaluate(t)
    for k in range(4):
        fd = (ref.evaluate(t + h)[k] - ref.evaluate(t - h)[k]) / (2 * h)
        np.testing.assert_allclose(d[k + 1], fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ref.evaluate(0.0)[0], [0.0, 0.0])
    # the acceleration points at the centre (R, 0): direction Omega t
    a = d[2]
    assert math.isclose(math.atan2(a[1], a[0]), ref.omega * t)


def test_acceleration_is_the_papers_eq3():
    veh = Vehicle()
    alpha, q = 0.7, np.array([3000.0, 5000.0])
    psi = -veh.inertia_top / veh.inertia_bottom * alpha
    c, s = math.cos(psi + alpha), math.sin(psi + alpha)
    J_pa = np.array([[c, -s], [s, c]])
    th, k = math.pi / 6, 0.001
    J_th = np.diag([math.cos(th), math.sin(th)]) @ np.array([[k, k], [k, -k]])
    expected = J_pa @ J_th @ q / veh.mass
    np.testing.assert_allclose(veh.acceleration(veh.mid_line(alpha), q), expected)


CIRCLE_RP = CircleReference(10.0, 10.0).kernel_parameters()


def _problem(loop, t, s, P, RP=CIRCLE_RP):
    ref, B, nu = np.zeros((5, 2)), np.zeros((2, 3)), np.zeros(2)
    lo, hi, up = np.zeros(3), np.zeros(3), np.zeros(3)
    n = D.build_problem(loop, t, s, P, RP, ref, B, nu, lo, hi, up, True)
    return B[:, :n], nu, lo[:n], hi[:n], up[:n]


def _accel(veh, w, alpha):
    return veh.acceleration(veh.mid_line(alpha), np.asarray(w) ** 2)


def test_fl3_effectiveness_is_the_derivative_of_the_acceleration():
    sc = load_scenario("fl3")
    veh, P = sc.vehicle, sc.parameter_vector()
    rng = np.random.default_rng(1)
    for _ in range(5):
        w = rng.uniform(50, 300, 2)
        alpha = rng.uniform(-3, 3)
        s = np.array([0.1, 0.2, 0.3, 0.4, *w, alpha])
        B, *_ = _problem(L.FL3, 0.3, s, P)
        u = rng.normal(size=3)
        h = 1e-6
        jerk_fd = (_accel(veh, w + h * u[:2], alpha + h * u[2])
                   - _accel(veh, w - h * u[:2], alpha - h * u[2])) / (2 * h)
        np.testing.assert_allclose(B @ u, jerk_fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("variant", ["exact", "paper_eq27"])
def test_fl4_snap_is_drift_plus_effectiveness(variant):
    sc = load_scenario("fl4", [f"controller.effectiveness={variant}"])
    veh, P = sc.vehicle, sc.parameter_vector()
    rng = np.random.default_rng(2)
    w, dw = rng.uniform(50, 300, 2), rng.normal(0, 5, 2)
    alpha, dalpha = 0.4, 1.7
    u = rng.normal(size=3)
    # snap = d^2 a / dt^2 along w(t) = w + dw t + u t^2/2 (alpha likewise), by differences
    def a_of(t):
        return _accel(veh, w + dw * t + 0.5 * u[:2] * t * t,
                      alpha + dalpha * t + 0.5 * u[2] * t * t)
    h = 1e-3
    snap_fd = (a_of(h) - 2 * a_of(0.0) + a_of(-h)) / h**2
    s = np.array([0, 0, 0, 0, *w, *dw, alpha, dalpha], dtype=float)
    B, nu, *_ = _problem(L.FL4, 0.0, s, P)
    # nu is nu4 - M; recover M from the same state with zero gains and the reference snap
    P0 = P.copy()
    P0[L.P_K1:L.P_K4 + 1] = 0.0
    ref = CircleReference().evaluate(0.0)
    _, nu0, *_ = _problem(L.FL4, 0.0, s, P0)
    M = ref[4] - nu0
    pred = M + B @ u
    if variant == "exact":
        np.testing.assert_allclose(pred, snap_fd, rtol=1e-5, atol=1e-5)
    else:  # the printed eq. 27 misses the factor (1 - r) on the tilt column
        r = veh.r
        assert not np.allclose(pred, snap_fd, rtol=1e-3)
        np.testing.assert_allclose(M + B @ (u * [1, 1, 1 - r]), snap_fd, rtol=1e-5, atol=1e-5)


def test_gait_problem_is_the_static_inversion_of_eq20():
    sc = load_scenario("gait")
    veh, P = sc.vehicle, sc.parameter_vector()
    t = 0.8
    s = np.array([0.5, -1.0, 2.0, -3.0])
    B, nu, lo, hi, _ = _problem(L.GAIT, t, s, P)
    np.testing.assert_allclose(B, veh.effectiveness(sc.reference.omega * t))
    ref = sc.reference.evaluate(t)
    k1, k2 = sc.get("controller.gains")
    np.testing.assert_allclose(nu, ref[2] + k1 * (ref[1] - s[2:4]) + k2 * (ref[0] - s[:2]))
    assert np.all(lo == 0.0) and np.all(np.isinf(hi))
