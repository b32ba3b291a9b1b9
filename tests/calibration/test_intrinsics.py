"""Intrinsics from the twin's views against its true lens (320x240 here; the 640x480 figure is the CLI test)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nbs_edge.calibration.detect import TooFewViewsError, detect_views
from nbs_edge.calibration.intrinsics import solve_intrinsics
from nbs_edge.geometry import FisheyeCamera, PinholeCamera
from tests.calibration.conftest import kinematics, rendered
from tests.torch_threads import one_thread

N_VIEWS = 14


@pytest.fixture(scope="module")
def views():
    return rendered("intrinsics", N_VIEWS)


def _errors(cam, truth):
    return (abs(cam.fx / truth.fx - 1), abs(cam.fy / truth.fy - 1), abs(cam.cx - truth.cx), abs(cam.cy - truth.cy))


def test_pinhole_reaches_the_true_lens(views):
    spec = views.world.scene.board.spec
    res = solve_intrinsics(detect_views(views.named(), spec), spec)
    truth = views.world.camera
    efx, efy, ecx, ecy = _errors(res.camera, truth)
    assert res.views_used == N_VIEWS and not res.rejected
    assert efx < 0.005 and efy < 0.005 and ecx < 3 and ecy < 3
    assert res.rms_px < 0.5
    assert len(res.camera.dist) == 4 and np.allclose(res.camera.dist, truth.dist, atol=0.02)
    assert 0.3 < res.coverage() <= 1.0
    # the per-view errors are what the solved model gives: recompute one through the pose and OpenCV
    from nbs_edge.calibration.pnp import reprojection_residuals

    name = next(iter(res.per_view_px))
    v = next(v for v in detect_views(views.named(), spec).views if v.name == name)
    r = reprojection_residuals(spec.corner_points()[v.ids], v.corners_cv, res.T_camera_board[name], res.camera)
    assert np.sqrt(np.mean(np.sum(r * r, axis=1))) == pytest.approx(res.per_view_px[name], rel=1e-6)


@pytest.mark.parametrize(("terms", "n"), [("k3", 5), ("rational", 8)])
def test_extra_terms_only_on_request(views, terms, n):
    spec = views.world.scene.board.spec
    res = solve_intrinsics(detect_views(views.named(), spec), spec, terms=terms)
    assert len(res.camera.dist) == n and res.terms == terms and res.rms_px < 0.5


def test_a_bad_view_is_rejected_by_its_reprojection_error(views):
    spec = views.world.scene.board.spec
    det = detect_views(views.named(), spec)
    rng = np.random.default_rng(3)
    bad = det.views[4]
    det.views[4] = dataclasses.replace(bad, corners_cv=bad.corners_cv + rng.normal(0, 2.5, bad.corners_cv.shape))
    res = solve_intrinsics(det, spec)
    assert list(res.rejected) == [bad.name] and res.rejected[bad.name] > 1.0
    kept = _errors(res.camera, views.world.camera)
    assert kept[0] < 0.005 and res.rms_px < 0.5
    raw = solve_intrinsics(det, spec, reject_factor=1e9, reject_floor_px=1e9)
    assert not raw.rejected and raw.rms_px > 3 * res.rms_px


def test_views_without_a_board_are_skipped_by_name_and_too_few_fail_naming_them(views):
    spec = views.world.scene.board.spec
    blank = np.zeros_like(views.images[0])
    noise = np.random.default_rng(0).integers(0, 255, views.images[0].shape, dtype=np.uint8)
    named = [("black.png", blank), *views.named()[:4], ("noise.png", noise)]
    det = detect_views(named, spec)
    assert [s.name for s in det.skipped] == ["black.png", "noise.png"]
    assert all("no board markers" in s.reason for s in det.skipped)
    with pytest.raises(TooFewViewsError) as err:
        solve_intrinsics(det, spec, min_views=6)
    msg = str(err.value)
    assert "4 view(s) with a board, need at least 6" in msg and "black.png" in msg and "noise.png" in msg


def test_fisheye_model_on_fisheye_views():
    from nbs_edge.calibration.poses import PoseSetOptions, plan_board_poses

    world = rendered("intrinsics", N_VIEWS).world
    board = world.scene.board
    fe = FisheyeCamera(320, 240, 150.0, 150.0, 161.0, 119.0, (0.03, -0.01, 0.002, 0.0))
    proxy = PinholeCamera.from_fov(320, 240, 90.0)  # plans views the fisheye sees
    opts = dataclasses.replace(PoseSetOptions.intrinsics(12), radius_m=(0.22, 0.35))
    with one_thread():
        poses = plan_board_poses(board.T_base_board, board.spec.corner_points(), proxy,
                                 np.asarray(world.cfg.hand_eye.T_tcp_camera), kinematics(), world.cfg.planning,
                                 world.cfg.arm.workspace, opts)
    named = [(p.name, world.renderer.render(fe, p.T_base_camera).color) for p in poses]
    res = solve_intrinsics(detect_views(named, board.spec), board.spec, model="fisheye")
    assert isinstance(res.camera, FisheyeCamera) and res.views_used >= 8
    assert abs(res.camera.fx / fe.fx - 1) < 0.01 and abs(res.camera.fy / fe.fy - 1) < 0.01
    assert abs(res.camera.cx - fe.cx) < 2 and abs(res.camera.cy - fe.cy) < 2 and res.rms_px < 0.5
