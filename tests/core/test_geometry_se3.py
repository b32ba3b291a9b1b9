"""SE(3) helpers against closed forms and scipy's Rotation as an independent reference."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nbs_edge import geometry as g
from nbs_edge.errors import DataError

rng = np.random.default_rng(0)


def random_pose() -> np.ndarray:
    return g.make_pose(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.normal(size=3))


def test_inverse_and_compose():
    for _ in range(20):
        A, B = random_pose(), random_pose()
        assert np.allclose(g.inverse(A), np.linalg.inv(A), atol=1e-12)
        assert np.allclose(g.compose(A, g.inverse(A)), np.eye(4), atol=1e-12)
        p = rng.normal(size=(5, 3))
        assert np.allclose(g.transform_points(g.compose(A, B), p), g.transform_points(A, g.transform_points(B, p)))


def test_batched_inverse():
    Ts = np.stack([random_pose() for _ in range(4)])
    assert np.allclose(g.inverse(Ts), np.linalg.inv(Ts), atol=1e-12)


def test_quaternion_matches_scipy_and_round_trips():
    for _ in range(50):
        r = Rotation.random(random_state=rng.integers(1 << 30))
        q = r.as_quat()  # xyzw
        assert np.allclose(g.quat_to_matrix(q), r.as_matrix(), atol=1e-12)
        q2 = g.matrix_to_quat(r.as_matrix())
        assert np.allclose(q2, q if q[3] >= 0 else -q, atol=1e-10)
        assert q2[3] >= 0


def test_quaternion_near_180_degrees():
    R = Rotation.from_rotvec([np.pi - 1e-9, 0, 0]).as_matrix()
    assert np.allclose(g.quat_to_matrix(g.matrix_to_quat(R)), R, atol=1e-9)


def test_axis_angle_matches_scipy():
    for _ in range(50):
        v = rng.normal(size=3) * rng.uniform(0, 3)
        assert np.allclose(g.axis_angle_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
        assert np.allclose(g.matrix_to_axis_angle(g.axis_angle_to_matrix(v)), Rotation.from_rotvec(v).as_rotvec(),
                           atol=1e-9)
    assert np.allclose(g.axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    assert g.rotation_angle(g.axis_angle_to_matrix([0, 0, 0.7])) == pytest.approx(0.7)


def test_bad_quaternion_is_rejected():
    with pytest.raises(DataError):
        g.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(DataError):
        g.quat_to_matrix([np.nan, 0, 0, 1])


def test_look_at_points_axis_at_target_with_horizontal_x():
    eye, target = np.array([0.8, 0.3, 0.5]), np.array([0.5, 0.0, 0.05])
    T = g.look_at(eye, target)
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    z = R[:, 2]
    assert np.allclose(z, (target - eye) / np.linalg.norm(target - eye))
    assert abs(R[2, 0]) < 1e-12  # image x axis horizontal
    assert R[2, 1] < 0  # image y (down) points downwards in the world
    # the target projects to the principal point
    cam = g.PinholeCamera(64, 48, 50, 50, 32, 24)
    uv, ok = cam.project(g.transform_points(g.inverse(T), target))
    assert ok and np.allclose(uv, [32, 24])


def test_look_at_degenerate_inputs():
    with pytest.raises(DataError):
        g.look_at([0, 0, 1], [0, 0, 1])
    with pytest.raises(DataError):
        g.look_at([0, 0, 1], [0, 0, 0])  # straight down: x undefined
