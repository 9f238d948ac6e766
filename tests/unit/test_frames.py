import math

import numpy as np
import pytest

from sitl import frames as f


def test_that_euler_and_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for r, p, y in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(200, 3)):
        q = f.euler_to_quat(r, p, y)
        assert sum(v * v for v in q) == pytest.approx(1.0)
        assert f.quat_to_euler(q) == pytest.approx((r, p, y), abs=1e-9)
        R = f.quat_to_rotmat(q)
        assert np.allclose(R @ R.T, np.eye(3))
        assert np.allclose(f.quat_to_rotmat(f.rotmat_to_quat(R)), R)


def test_that_a_yawed_body_forward_vector_points_along_the_heading():
    q = f.euler_to_quat(0.0, 0.0, math.pi / 2)  # facing east
    assert f.quat_rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert f.body_to_ned_yaw_only((3.0, 0.0, 1.0), math.pi / 2) == pytest.approx((0.0, 3.0, 1.0), abs=1e-12)
    # nose-down pitch: body x tilts towards +down
    q = f.euler_to_quat(0.0, -0.3, 0.0)
    assert f.quat_rotate(q, (1.0, 0.0, 0.0))[2] == pytest.approx(math.sin(0.3))


def test_that_multiplication_composes_rotations():
    a, b = f.euler_to_quat(0.1, 0.2, 0.3), f.euler_to_quat(-0.4, 0.5, 1.0)
    assert np.allclose(f.quat_to_rotmat(f.quat_multiply(a, b)), f.quat_to_rotmat(a) @ f.quat_to_rotmat(b))


def test_that_the_camera_looks_along_body_x_with_y_down():
    assert f.R_CAM_FROM_BODY @ np.array([1.0, 0, 0]) == pytest.approx([0, 0, 1])  # forward = optical z
    assert f.R_CAM_FROM_BODY @ np.array([0, 1.0, 0]) == pytest.approx([1, 0, 0])  # right = image x
    assert f.R_CAM_FROM_BODY @ np.array([0, 0, 1.0]) == pytest.approx([0, 1, 0])  # down = image y


def test_that_the_map_projection_round_trips_and_has_the_right_scale():
    lat0, lon0, alt0 = 47.397742, 8.545594, 488.0
    lat, lon, alt = f.ned_to_geodetic(60.0, -10.0, -3.0, lat0, lon0, alt0)
    assert (lat - lat0) * math.pi / 180 * f.EARTH_RADIUS_M == pytest.approx(60.0, rel=1e-6)
    assert alt == pytest.approx(491.0)
    assert f.geodetic_to_ned(lat, lon, alt, lat0, lon0, alt0) == pytest.approx((60.0, -10.0, -3.0), abs=1e-6)
    assert f.wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
