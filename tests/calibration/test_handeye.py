"""Hand-eye: OpenCV's methods against exact synthetic poses and the twin's true T_tcp_camera; consistency;
degenerate pose sets refused with the reason before any solve."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.detect import detect_views
from nbs_edge.calibration.handeye import (
    METHODS,
    DegeneratePoseSetError,
    board_consistency,
    check_pose_set,
    pose_error,
    solve_hand_eye,
)
from nbs_edge.calibration.pnp import board_pose
from nbs_edge.geometry import axis_angle_to_matrix, inverse, make_pose
from tests.calibration.conftest import rendered, true_hand_eye

SPEC = BoardSpec()
X_TRUE = make_pose(axis_angle_to_matrix([0.1, -0.2, 3.0]), [0.01, 0.06, 0.02])
BOARD = make_pose(axis_angle_to_matrix([np.pi, 0.0, 0.3]), [0.5, -0.1, 0.0])


def _rot(axis, deg):
    return make_pose(axis_angle_to_matrix(np.radians(deg) * np.asarray(axis, float)), np.zeros(3))


def synthetic(n=12, seed=0, axes=None):
    """Arm poses (rotations about random axes, or about ``axes`` only) and the exact board poses they see."""
    rng = np.random.default_rng(seed)
    A, B = [], []
    base = make_pose(axis_angle_to_matrix([np.pi, 0, 0]), [0.45, 0.0, 0.4])
    for i in range(n):
        axis = rng.normal(size=3) if axes is None else np.asarray(axes[i % len(axes)], float)
        T = base @ _rot(axis / np.linalg.norm(axis), rng.uniform(10, 35))
        T[:3, 3] += rng.uniform(-0.08, 0.08, 3)
        A.append(T)
        B.append(inverse(T @ X_TRUE) @ BOARD)
    return A, B


def test_every_method_recovers_exact_poses_and_the_board_is_one_pose():
    A, B = synthetic()
    res = solve_hand_eye(A, B, SPEC)
    assert set(res.methods) == set(METHODS) and res.method in METHODS
    for r in res.methods.values():
        e_m, e_deg = pose_error(r.T_tcp_camera, X_TRUE)
        assert e_m < 1e-6 and e_deg < 1e-5
    assert res.consistency_mm < 1e-4 and res.consistency_deg < 1e-5
    assert np.allclose(res.consistency.T_base_board, BOARD, atol=1e-6)
    s = res.summary()
    assert set(s) == {"method", "translation_m", "rotation_quat_xyzw", "consistency_mm", "consistency_deg"}


def test_consistency_measures_a_wrong_transform():
    A, B = synthetic()
    off = X_TRUE @ make_pose(np.eye(3), [0.003, 0.0, 0.0])
    c = board_consistency(np.asarray(A), np.asarray(B), off, SPEC)
    # the board origins predicted from each view scatter by R_i * 3 mm: rotations differ, so does the error
    assert 0.5 < c.translation_mm < 3.0 and c.rotation_deg < 1e-6
    turned = X_TRUE @ _rot([0, 1, 0], 0.5)
    assert board_consistency(np.asarray(A), np.asarray(B), turned, SPEC).rotation_deg > 0.1


def test_the_most_consistent_method_is_chosen():
    A, B = synthetic(n=14, seed=2)
    rng = np.random.default_rng(5)
    B = [b @ make_pose(axis_angle_to_matrix(np.radians(0.05) * rng.normal(size=3)), 5e-4 * rng.normal(size=3))
         for b in B]
    res = solve_hand_eye(A, B, SPEC)
    corners = {m: r.consistency.corners_mm for m, r in res.methods.items()}
    assert res.method == min(corners, key=corners.get)


@pytest.mark.parametrize(("make", "needle"), [
    (lambda: synthetic(6, axes=[[0, 0, 1]]), "about one axis"),
    (lambda: synthetic(2), "need at least 3"),
    (lambda: ([make_pose(np.eye(3), [0.4 + 0.05 * i, 0.0, 0.4]) for i in range(5)], None), "pure translations"),
])
def test_degenerate_pose_sets_are_refused_before_solving(monkeypatch, make, needle):
    A, B = make()
    B = B or [np.eye(4)] * len(A)

    def no_solve(*a, **k):
        raise AssertionError("calibrateHandEye must not run on a degenerate set")

    monkeypatch.setattr(cv2, "calibrateHandEye", no_solve)
    with pytest.raises(DegeneratePoseSetError, match=needle):
        solve_hand_eye(A, B, SPEC)


def test_two_rotation_axes_are_too_few():
    # x by 60 deg, then a small turn about z: pairwise motions are about x, z and (nearly) x again
    poses = [np.eye(4), _rot([1, 0, 0], 60), _rot([1, 0, 0], 60) @ _rot([0, 0, 1], 8)]
    with pytest.raises(DegeneratePoseSetError, match="only 2 distinct axes"):
        check_pose_set(poses)


@pytest.fixture(scope="module")
def twin():
    s = rendered("hand_eye", 14)
    spec = s.world.scene.board.spec
    det = detect_views(s.named(), spec)
    assert len(det.views) == 14
    B = [board_pose(v, spec, s.world.camera).T_camera_board for v in det.views]
    return s, spec, B


def test_twin_hand_eye_within_2_mm_and_0_3_deg(twin):
    s, spec, B = twin
    assert s.world.cfg.sim.sensor.pose_noise_trans_m > 0 and s.world.cfg.sim.sensor.pose_noise_rot_deg > 0
    X = true_hand_eye(s.world.cfg)
    nominal = np.asarray(s.world.cfg.hand_eye.T_tcp_camera)
    assert pose_error(nominal, X)[0] > 0.007  # the nominal transform is far off the truth
    res = solve_hand_eye(s.T_base_tcp, B, spec)
    e_m, e_deg = pose_error(res.T_tcp_camera, X)
    assert e_m < 0.002 and e_deg < 0.3
    assert res.consistency_mm < 1.0 and res.consistency_deg < 0.2


def test_twin_hand_eye_with_arm_repeatability_noise(twin):
    """Arm poses off by the Gen3's repeatability (0.1 mm, ~0.01 deg) per pose still give the figures."""
    s, spec, B = twin
    rng = np.random.default_rng(11)
    A = [a @ make_pose(axis_angle_to_matrix(np.radians(0.01) * rng.normal(size=3)), 1e-4 * rng.normal(size=3))
         for a in s.T_base_tcp]
    e_m, e_deg = pose_error(solve_hand_eye(A, B, spec).T_tcp_camera, true_hand_eye(s.world.cfg))
    assert e_m < 0.002 and e_deg < 0.3
