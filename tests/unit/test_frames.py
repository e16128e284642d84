import math

import numpy as np
import pytest

from protocols import frames as fr

S = math.sqrt(0.5)


def _rand_quats(n, seed=0):
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same_rotation(q1, q2, tol=1e-12):
    """Equal up to the quaternion sign."""
    q1, q2 = np.asarray(q1), np.asarray(q2)
    return min(np.abs(q1 - q2).max(), np.abs(q1 + q2).max()) < tol


def test_world_vectors_swap_and_negate():
    assert fr.enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    assert fr.ned_to_enu([2.0, 1.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    v = np.random.default_rng(1).standard_normal((50, 3))
    np.testing.assert_array_equal(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    np.testing.assert_array_equal(fr.enu_to_ned(v), v @ fr.R_NED_ENU.T)


def test_body_vectors_flip_y_and_z():
    assert fr.flu_to_frd([1.0, 2.0, 3.0]).tolist() == [1.0, -2.0, -3.0]
    v = np.random.default_rng(2).standard_normal((50, 3))
    np.testing.assert_array_equal(fr.frd_to_flu(fr.flu_to_frd(v)), v)


def test_inputs_are_not_modified_and_shapes_are_checked():
    v = np.array([1.0, 2.0, 3.0])
    fr.flu_to_frd(v)
    fr.enu_to_ned(v)
    assert v.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError):
        fr.enu_to_ned([1.0, 2.0])
    with pytest.raises(ValueError):
        fr.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0])


def test_fixed_rotations_are_the_stated_matrices():
    np.testing.assert_allclose(fr.quat_to_rot(fr.Q_NED_ENU), fr.R_NED_ENU, atol=1e-15)
    np.testing.assert_allclose(fr.quat_to_rot(fr.Q_FLU_FRD), fr.R_FLU_FRD, atol=1e-15)


def test_facing_east_in_enu_is_heading_90_in_ned():
    # Identity q_WB: body x (forward) along world x = east. NED heading east = yaw +90 deg.
    q = fr.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0])
    assert _same_rotation(q, [S, 0.0, 0.0, S])


def test_yaw_90_in_enu_faces_north_which_is_the_ned_identity():
    # ENU yaw +90 deg (east towards north): body forward points north -> NED yaw 0.
    q_enu = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    assert _same_rotation(fr.quat_enu_flu_to_ned_frd(q_enu), [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("psi", np.linspace(-3.0, 3.0, 7))
def test_enu_yaw_psi_is_ned_heading_pi_over_2_minus_psi(psi):
    q_enu = [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)]
    h = math.pi / 2 - psi
    assert _same_rotation(fr.quat_enu_flu_to_ned_frd(q_enu), [math.cos(h / 2), 0, 0,
                                                             math.sin(h / 2)])


def test_quaternion_map_matches_the_product_and_the_matrices():
    q = _rand_quats(200)
    q_ned = fr.quat_enu_flu_to_ned_frd(q)
    prod = fr.quat_mul(fr.quat_mul(fr.Q_NED_ENU, q), fr.Q_FLU_FRD)
    for a, b in zip(q_ned, prod, strict=True):
        assert _same_rotation(a, b)
    # R_NED_FRD = R_NED_ENU R_ENU_FLU R_FLU_FRD
    expect = fr.R_NED_ENU @ fr.quat_to_rot(q) @ fr.R_FLU_FRD
    np.testing.assert_allclose(fr.quat_to_rot(q_ned), expect, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q_ned, axis=1), 1.0, atol=1e-12)


def test_quaternion_round_trip_is_exact_up_to_rounding():
    q = _rand_quats(200, seed=3)
    back = fr.quat_ned_frd_to_enu_flu(fr.quat_enu_flu_to_ned_frd(q))
    np.testing.assert_allclose(back, q, atol=1e-15)


def test_a_body_vector_lands_on_the_same_world_direction_in_both_conventions():
    q = _rand_quats(50, seed=4)
    b = np.random.default_rng(5).standard_normal((50, 3))
    b[0] = [1.0, 0.0, 0.0]  # body forward is forward in both: FLU x = FRD x
    assert fr.flu_to_frd(b[0]).tolist() == [1.0, 0.0, 0.0]
    w_enu = np.einsum("nij,nj->ni", fr.quat_to_rot(q), b)
    w_ned = np.einsum("nij,nj->ni", fr.quat_to_rot(fr.quat_enu_flu_to_ned_frd(q)),
                      fr.flu_to_frd(b))
    np.testing.assert_allclose(fr.enu_to_ned(w_enu), w_ned, atol=1e-12)


def test_geodetic_home_and_small_offsets():
    lat, lon, alt = fr.local_to_geodetic([0.0, 0.0, 0.0])
    assert (lat, lon, alt) == (fr.PX4_HOME.lat_deg, fr.PX4_HOME.lon_deg, fr.PX4_HOME.alt_m)
    lat, lon, alt = fr.local_to_geodetic([0.0, 100.0, 5.0])  # 100 m north, 5 m up
    assert lat - fr.PX4_HOME.lat_deg == pytest.approx(math.degrees(100.0 / fr.EARTH_RADIUS_M))
    assert lon == pytest.approx(fr.PX4_HOME.lon_deg, abs=1e-12)
    assert alt == pytest.approx(493.0)
    lat, lon, _ = fr.local_to_geodetic([100.0, 0.0, 0.0])  # 100 m east
    dlon = math.degrees(100.0 / (fr.EARTH_RADIUS_M * math.cos(math.radians(lat))))
    assert lon - fr.PX4_HOME.lon_deg == pytest.approx(dlon, rel=1e-6)


def test_geodetic_round_trip():
    for p in np.random.default_rng(6).uniform(-5000.0, 5000.0, (100, 3)):
        back = fr.geodetic_to_local(*fr.local_to_geodetic(p))
        np.testing.assert_allclose(back, p, atol=1e-6)
    home = fr.Home(-33.9, 151.2, 10.0)
    p = np.array([12.0, -7.0, 3.0])
    np.testing.assert_allclose(fr.geodetic_to_local(*fr.local_to_geodetic(p, home), home), p,
                               atol=1e-6)
