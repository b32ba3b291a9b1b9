"""Camera models against OpenCV (cv2.projectPoints, cv2.fisheye.projectPoints) and by round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera

rng = np.random.default_rng(1)


def points_in_front(n: int) -> np.ndarray:
    p = rng.uniform([-0.4, -0.3, 0.5], [0.4, 0.3, 2.0], size=(n, 3))
    return p


@pytest.mark.parametrize("dist", [(), (0.1, -0.05, 0.001, -0.002), (-0.2, 0.05, 0.0005, 0.001, -0.01),
                                  (0.1, 0.01, 0.001, 0.001, 0.001, 0.05, 0.01, 0.002)])
def test_pinhole_projection_matches_opencv(dist):
    cam = PinholeCamera(320, 240, 300.0, 310.0, 161.3, 119.2, dist)
    p = points_in_front(200)
    uv, ok = cam.project(p)
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, np.array(dist, dtype=np.float64))
    assert ok.all()
    assert np.allclose(uv, ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("dist", [(), (0.1, -0.05, 0.001, -0.002)])
def test_pinhole_unproject_round_trip_and_opencv_undistort(dist):
    cam = PinholeCamera(320, 240, 300.0, 300.0, 160.0, 120.0, dist)
    p = points_in_front(100)
    uv, _ = cam.project(p)
    back = cam.unproject(uv, p[:, 2])
    assert np.allclose(back, p, atol=1e-7)
    if dist:
        ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.array(dist)).reshape(-1, 2)
        assert np.allclose(cam.undistort_normalized((uv - [cam.cx, cam.cy]) / [cam.fx, cam.fy]), ref, atol=1e-6)


def test_points_behind_the_camera_are_flagged():
    cam = PinholeCamera(64, 48, 50, 50, 32, 24)
    _, ok = cam.project(np.array([[0, 0, -1.0], [0, 0, 1.0], [0, 0, 0.0]]))
    assert ok.tolist() == [False, True, False]


def test_backproject_depth_plane():
    cam = PinholeCamera(40, 30, 35.0, 36.0, 19.5, 15.5)
    depth = np.full((30, 40), 1.25, np.float32)
    pts = cam.backproject_depth(depth)
    assert pts.shape == (30, 40, 3)
    assert np.allclose(pts[..., 2], 1.25)
    uv, _ = cam.project(pts.reshape(-1, 3))
    assert np.allclose(uv.reshape(30, 40, 2), cam.pixel_grid(), atol=1e-9)
    with pytest.raises(DataError):
        cam.backproject_depth(np.zeros((10, 10), np.float32))


def test_rays_are_unit_and_through_pixels():
    cam = PinholeCamera(8, 6, 10, 10, 4, 3)
    r = cam.rays()
    assert np.allclose(np.linalg.norm(r, axis=-1), 1)
    uv, _ = cam.project(r.reshape(-1, 3))
    assert np.allclose(uv.reshape(6, 8, 2), cam.pixel_grid())


def test_resize_and_crop_are_consistent_with_projection():
    cam = PinholeCamera(320, 240, 300.0, 300.0, 160.0, 120.0)
    p = points_in_front(50)
    uv, _ = cam.project(p)
    half = cam.resized(160, 120)
    uv_h, _ = half.project(p)
    assert np.allclose(uv_h, uv / 2)
    crop = cam.cropped(10, 20, 100, 80)
    uv_c, _ = crop.project(p)
    assert np.allclose(uv_c, uv - [10, 20])
    with pytest.raises(DataError):
        cam.cropped(300, 0, 100, 10)


def test_invalid_intrinsics_rejected():
    with pytest.raises(DataError, match="focal"):
        PinholeCamera(64, 48, 0.0, 50, 32, 24)
    with pytest.raises(DataError, match="size"):
        PinholeCamera(0, 48, 50, 50, 32, 24)
    with pytest.raises(DataError):
        PinholeCamera(64, 48, 50, 50, 32, 24, (0.1,))


def test_dict_round_trip():
    cam = PinholeCamera(64, 48, 50, 51, 32.5, 24.5, (0.1, 0.0, 0.0, 0.0))
    assert PinholeCamera.from_dict(cam.to_dict()) == cam
    assert PinholeCamera.from_K(cam.K, 64, 48, cam.dist) == cam


def test_fisheye_matches_opencv_and_round_trips():
    k = (0.05, -0.01, 0.002, -0.0005)
    cam = FisheyeCamera(640, 640, 250.0, 251.0, 320.5, 319.5, k)
    # include wide angles (up to ~80 degrees off axis)
    d = rng.normal(size=(300, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    uv, ok = cam.project(d)
    ref, _ = cv2.fisheye.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, np.array(k))
    assert ok.all()
    assert np.allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    rays = cam.unproject_rays(uv)
    assert np.allclose(rays, d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-8)
    assert cam.rays().shape == (640, 640, 3)
