"""The calibration twin: the board is mapped exactly, the lens bends the pixel rays exactly, and the camera
renders from the true hand-eye while frames report the nominal one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nbs_edge.calibration.cvmodel import cv_dist, cv_K
from nbs_edge.calibration.detect import BoardDetector, BoardView
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, inverse, look_at, transform_points
from nbs_edge.sims.renderer import Renderer, pixel_rays
from nbs_edge.sims.scenes import build_scene
from nbs_edge.sims.world import SimWorld
from tests.calibration.conftest import LENS, calib_config, true_hand_eye


@pytest.mark.parametrize("eye_offset", [(0.0, 0.0, 0.42), (-0.18, 0.12, 0.33)])
def test_detected_corners_sit_where_the_true_board_projects(eye_offset):
    scene = build_scene("calib")
    board = scene.board
    cam = PinholeCamera.from_fov(320, 240, 60.0)
    c = scene.object_center
    up = (1.0, 0.0, 0.0) if eye_offset[:2] == (0.0, 0.0) else (0.0, 0.0, 1.0)
    T_world_cam = look_at(c + np.asarray(eye_offset), c, up)
    image = Renderer(scene).render(cam, T_world_cam).color
    det = BoardDetector(board.spec).detect("v", image)
    assert isinstance(det, BoardView) and det.n == board.spec.n_corners
    truth = transform_points(inverse(T_world_cam) @ board.T_base_board, board.spec.corner_points()[det.ids])
    uv, _ = cam.project(truth)  # nbs-edge pixel convention; OpenCV's is half a pixel less
    err = np.linalg.norm(det.corners_cv + 0.5 - uv, axis=1)
    assert err.mean() < 0.15 and err.max() < 0.4


def test_lens_rays_reproject_onto_their_pixel_centres_through_opencv():
    cam = PinholeCamera(200, 150, 180.0, 181.0, 101.3, 74.2, LENS + (0.01,))
    rays = pixel_rays(cam).reshape(-1, 3)
    uv, _ = cv2.projectPoints(rays[:, None, :], np.zeros(3), np.zeros(3), cv_K(cam), cv_dist(cam))
    v, u = np.mgrid[0:150, 0:200]
    expected = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)  # OpenCV: pixel centres at integers
    assert np.abs(uv.reshape(-1, 2) - expected).max() < 1e-5
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)


def test_a_lens_that_folds_over_the_image_is_refused():
    cam = PinholeCamera(320, 240, 120.0, 120.0, 160.0, 120.0, (-1.2, 0.0, 0.0, 0.0))
    with pytest.raises(DataError, match="cannot be inverted"):
        pixel_rays(cam)


def test_camera_renders_from_the_true_hand_eye_and_reports_the_nominal_one():
    cfg = calib_config(64, 48)
    cfg.sim.sensor.pose_noise_trans_m = 0.0
    cfg.sim.sensor.pose_noise_rot_deg = 0.0
    world = SimWorld(cfg)
    X_true, X_nom = true_hand_eye(cfg), np.asarray(cfg.hand_eye.T_tcp_camera)
    view = world.camera_view(3)
    A = world.T_base_tcp
    assert np.allclose(view.T_base_camera_true, A @ X_true, atol=1e-12)
    assert np.allclose(view.frame.T_base_camera, A @ X_nom, atol=1e-12)
    assert world.camera.dist == LENS and view.frame.intrinsics.dist == LENS
    truth = world.calibration_truth()
    assert np.allclose(truth["T_tcp_camera"], X_true) and np.allclose(truth["T_tcp_camera_nominal"], X_nom)
    assert np.allclose(truth["T_base_board"], world.scene.board.T_base_board)


def test_without_a_true_hand_eye_the_twin_is_unchanged():
    cfg = calib_config(64, 48)
    cfg.sim.T_tcp_camera_true = None
    world = SimWorld(cfg)
    view = world.camera_view(0)
    assert np.allclose(view.T_base_camera_true, world.T_base_tcp @ np.asarray(cfg.hand_eye.T_tcp_camera))
