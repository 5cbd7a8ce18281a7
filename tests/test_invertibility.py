"""Issue 24, item 3: invertibility maps against their analytic singular sets.

Every reference here is built from the vehicle's equations (design sections 1, 3 and 10),
written out again in numpy, not from the code under test: the planar FL3 jerk's B, and the
tilt-rotor's J = diag(R / m, I^-1) W(w, alpha) with W the rotors' wrench derivatives.
"""

import math

import numpy as np
import pytest

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.analysis.invertibility import invertibility_map

# -- planar ----------------------------------------------------------------------------------


def _fl3_B(w1, w2, alpha, kf=0.001, m=1.0, theta=math.pi / 6, r=0.5):
    """jerk = B (w1', w2', alpha'): d/dt of a = (1/m) R(phi) J_theta q, phi = (1 - r) alpha."""
    phi = (1 - r) * alpha
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    Rp = R @ np.array([[0.0, -1.0], [1.0, 0.0]])
    e1 = kf * np.array([math.cos(theta), math.sin(theta)])
    e2 = kf * np.array([math.cos(theta), -math.sin(theta)])
    return np.column_stack([2 * w1 / m * R @ e1, 2 * w2 / m * R @ e2,
                            (1 - r) / m * Rp @ (e1 * w1 ** 2 + e2 * w2 ** 2)])


def test_planar_fl3_b_is_singular_exactly_where_both_speeds_are_zero():
    """The planar B loses rank only at omega1 = omega2 = 0 (both thrusts zero), and its
    scaled sigma_min is the analytic B's everywhere on the map."""
    m = invertibility_map("fl3", coordinates="omega1=-60:60,omega2=-60:60", points=25)
    assert m.coordinates == ("omega1", "omega2") and 0.0 in m.x and 0.0 in m.y
    assert m.singular_points.tolist() == [[0.0, 0.0]]
    assert m.contours == []  # 2 x 3: the singular set is a point
    scale = np.linalg.norm(_fl3_B(200.0, 200.0, 0.0), axis=0)  # the start's columns
    for j in range(0, 25, 4):
        for i in range(0, 25, 3):
            sv = np.linalg.svd(_fl3_B(m.x[i], m.y[j], 0.0) / scale, compute_uv=False)
            assert m.sigma_min[j, i] == pytest.approx(sv[-1], rel=1e-9, abs=1e-15)


def test_planar_gait_b_has_the_ratio_tan_theta_everywhere():
    """The gait's B = (1/m) R(phi) J_theta: scaled, its singular values are sqrt2 cos theta
    and sqrt2 sin theta at every time and state; never singular."""
    m = invertibility_map("gait", points=9)
    assert m.rank.min() == 2
    np.testing.assert_allclose(m.sigma_min / m.sigma_max, math.tan(math.pi / 6), rtol=1e-12)


# -- the tilt-rotor ----------------------------------------------------------------------------

_L, _KF, _KM, _MASS = 0.1785, 8.048e-6, 2.423e-7, 0.429
_I = np.diag([2.237568e-3, 2.985236e-3, 4.80374e-3])
_ARMS = [np.array(v, float) for v in [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0)]]
_SPIN = [-1, 1, -1, 1]
_WH = _MASS * 9.8 / (4 * _KF)


def _tiltrotor_J(w, alpha):
    """J = diag(R/m, I^-1) W: W's columns d(F, tau)/dw_i then d(F, tau)/dalpha_i."""
    cols_w, cols_a = [], []
    ez = np.array([0, 0, 1.0])
    for i, a in enumerate(_ARMS):
        u = math.cos(alpha[i]) * ez + math.sin(alpha[i]) * np.cross(a, ez)
        du = np.cross(a, u)
        p = _L * a
        cols_w.append(_KF * np.r_[u, np.cross(p, u) - _KM / _KF * _SPIN[i] * u])
        cols_a.append(_KF * w[i] * np.r_[du, np.cross(p, du) - _KM / _KF * _SPIN[i] * du])
    W = np.column_stack(cols_w + cols_a)
    T = np.zeros((6, 6))
    T[:3, :3] = np.eye(3) / _MASS  # level; an attitude R would multiply these rows
    T[3:, 3:] = np.linalg.inv(_I)
    return T @ W


def test_tiltrotor_j_keeps_its_rank_at_every_attitude_and_tilt():
    """A rotor's thrust and tilt columns span a plane that does not turn with its tilt, and
    R enters J as an orthogonal left factor: at hover thrust the scaled J has rank 6 at every
    attitude and tilt, the same singular values at every attitude, and at every tilt the
    analytic J's (they move a little: J = diag(R/m, I^-1) W, and I^-1 is not a rotation)."""
    w = np.full(4, _WH)
    scale = np.linalg.norm(_tiltrotor_J(w, np.zeros(4)), axis=0)
    ref = np.linalg.svd(_tiltrotor_J(w, np.zeros(4)) / scale, compute_uv=False)
    m = invertibility_map("tiltrotor", allocator="pinv", coordinates="roll,pitch", points=9)
    assert m.rank.min() == 6
    np.testing.assert_allclose(m.sigma_min, ref[-1], rtol=1e-9)
    np.testing.assert_allclose(m.sigma_max, ref[0], rtol=1e-9)
    for coords in ("alpha1,alpha2", "alpha1,alpha3"):
        m = invertibility_map("tiltrotor", allocator="pinv", coordinates=coords, points=9)
        a, b = (int(c[-1]) - 1 for c in coords.split(","))
        assert m.rank.min() == 6, coords
        for j, yv in enumerate(m.y):
            for i, xv in enumerate(m.x):
                al = np.zeros(4)
                al[a], al[b] = xv, yv
                sv = np.linalg.svd(_tiltrotor_J(w, al) / scale, compute_uv=False)
                assert m.sigma_min[j, i] == pytest.approx(sv[-1], rel=1e-9)
        assert np.ptp(m.sigma_min) > 1e-4 * m.sigma_min.max()  # they do move


def test_tiltrotor_j_loses_rank_only_with_two_rotors_stopped():
    """One stopped rotor keeps rank 6 (any three rotors' planes span R^6); over two
    opposite rotors' speeds at zero tilt it is singular at (0, 0) alone, over two adjacent
    ones nowhere: as the analytic J's rank says at every grid point."""
    for coords, at_origin in (("omega1,omega3", True), ("omega1,omega2", False)):
        m = invertibility_map("tiltrotor", allocator="pinv", coordinates=coords, points=11)
        a, b = (int(c[-1]) - 1 for c in coords.split(","))
        for j, yv in enumerate(m.y):
            for i, xv in enumerate(m.x):
                w = np.full(4, _WH)
                w[a], w[b] = xv * abs(xv), yv * abs(yv)
                sv = np.linalg.svd(_tiltrotor_J(w, np.zeros(4)), compute_uv=False)
                assert m.rank[j, i] == int(np.sum(sv > 1e-10 * sv[0])), (coords, xv, yv)
        assert (m.singular_points.tolist() == [[0.0, 0.0]]) is at_origin, coords
        if not at_origin:
            assert len(m.singular_points) == 0
    three = _tiltrotor_J(np.array([0.0, 0.0, 0.0, _WH]), np.array([0.3, -0.2, 0.5, 0.1]))
    assert np.linalg.matrix_rank(three, tol=1e-10 * np.linalg.norm(three, 2)) == 5


def test_two_opposite_rotors_stopped_are_singular_where_their_tilts_agree_mod_pi():
    """With w1 = w3 = 0 the two vanishing tilt columns leave a square J; its determinant is
    bilinear in (cos, sin) of alpha1 and alpha3 and (analytic J) proportional to
    sin(alpha1 - alpha3): the singular set is the lines alpha1 = alpha3 (mod pi)."""
    m = invertibility_map("tiltrotor", allocator="pinv", coordinates="alpha1,alpha3",
                          pinned={"omega1": 0.0, "omega3": 0.0}, points=37)
    assert m.dropped == ("dalpha1", "dalpha3") and m.det is not None
    assert m.contours
    for c in m.contours:
        assert np.max(np.abs(np.sin(c[:, 0] - c[:, 1]))) < 2e-3
    # the analytic determinant's shape, and the map's sign pattern against it
    w = np.array([0.0, _WH, 0.0, _WH])
    keep = [0, 1, 2, 3, 5, 7]

    def det(a1, a3):
        return np.linalg.det(_tiltrotor_J(w, np.array([a1, 0.0, a3, 0.0]))[:, keep])

    ratios = [det(a1, a3) / math.sin(a1 - a3) for a1, a3 in ((0.4, -1.1), (2.0, 0.3), (-2.5, 1.7))]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-9)
    big = np.abs(m.det) > 1e-6 * np.abs(m.det).max()
    ref = np.sign([[det(a1, a3) for a1 in m.x] for a3 in m.y])
    assert np.array_equal(np.sign(m.det)[big], ref[big])  # same columns, same order


def test_the_tiltrotor_gaits_pinned_system_map_matches_the_analytic_system():
    """The gait's square system [J; C] (C: alternating tilt and alternating thrust): where
    the map's normalised determinant is clear of zero, its sign is that of the analytic
    system's, and its rank is 8 exactly where the analytic system's is."""
    m = invertibility_map("tiltrotor", allocator="gait", coordinates="alpha1,alpha2", points=21)
    assert m.matrix.startswith("[J; C] (8 x 8)")
    Cw = np.zeros((2, 8))
    Cw[0, 4:] = [0.25, -0.25, 0.25, -0.25]
    Cw[1, :4] = [0.25, -0.25, 0.25, -0.25]
    w = np.full(4, _WH)
    scale = np.linalg.norm(_tiltrotor_J(w, np.zeros(4)), axis=0)
    C = Cw / scale
    C = C / np.linalg.norm(C, axis=1)[:, None]
    dets = np.zeros_like(m.det)
    for j, a2 in enumerate(m.y):
        for i, a1 in enumerate(m.x):
            S = np.vstack([_tiltrotor_J(w, np.array([a1, a2, 0.0, 0.0])) / scale, C])
            dets[j, i] = np.linalg.det(S) / np.prod(np.linalg.norm(S, axis=0))
            sv = np.linalg.svd(S, compute_uv=False)
            assert m.rank[j, i] == int(np.sum(sv > 1e-10 * sv[0]))
    np.testing.assert_allclose(m.det, dets, atol=1e-9 * np.abs(dets).max())


# -- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("args", [("fl3", "--map", "foo,omega1"),
                                  ("fl3", "--map", "alpha1,omega1"),
                                  ("tiltrotor", "--map", "alpha1,alpha1"),
                                  ("tiltrotor", "--map", "alpha1=3:1,alpha2"),
                                  ("tiltrotor", "--map-at", "omega9=0"),
                                  ("fl3", "--map-points", "2")])
def test_a_map_over_unknown_coordinates_exits_2_with_one_line(run_cli, args):
    """Issue 24: bad input to the map is one line naming what is accepted, before any of
    the long analyses runs."""
    rc, out, err = run_cli("analyze", *args, "--no-gain-scan")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "--map" in err or "map" in err


def test_the_api_refuses_a_map_over_one_coordinate_twice():
    with pytest.raises(ConfigError, match="two different coordinates"):
        invertibility_map("fl3", coordinates=("omega1", "omega1"))


@pytest.mark.slow  # the whole analyze of the 3-D loop (its Floquet analysis)
def test_analyze_writes_the_invertibility_map_to_json(run_cli, tmp_path):
    """The JSON name ``invertibility`` holds the grid, sigma_min and the contours."""
    import json

    out = tmp_path / "a.json"
    rc, text, err = run_cli("analyze", "tiltrotor", "--no-gain-scan", "--map-points", "9",
                            "--json", out)
    assert rc == 0, err
    inv = json.loads(out.read_text())["invertibility"]
    assert inv["coordinates"] == ["omega1", "omega3"]
    assert len(inv["grid"]["omega1"]) == 9 and len(inv["sigma_min"]) == 9
    assert inv["singular_points"] == [[0.0, 0.0]] and "contours" in inv
    assert "invertibility" in text
