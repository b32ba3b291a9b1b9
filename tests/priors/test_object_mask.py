"""Object mask from one point prompt, propagated through poses and depth (fallback and SAM2 paths)."""

from __future__ import annotations

import numpy as np
import pytest
from priors_fixtures import scene_camera, sphere_view

from nbs_edge.config import MaskConfig
from nbs_edge.errors import DataError
from nbs_edge.priors.object_mask import ObjectMaskTracker
from nbs_edge.priors.sam2_onnx import Sam2Onnx

AZIMUTHS = [0, 60, 120, 180, 240, 300]


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def run_track(tracker: ObjectMaskTracker, pose_noise_m: float = 0.0) -> list[float]:
    cam = scene_camera()
    rng = np.random.default_rng(0)
    out = []
    for i, az in enumerate(AZIMUTHS):
        v, r = sphere_view(cam, az, view_id=i)
        if pose_noise_m:  # the reported pose is slightly off
            T = v.T_world_camera.copy()
            T[:3, 3] += rng.normal(0, pose_noise_m, 3)
            v = type(v)(v.rgb, v.depth, cam, T, view_id=i)
        if i == 0:
            ys, xs = np.nonzero(r["object"])
            mask = tracker.start(v, (float(xs.mean()), float(ys.mean())))
        else:
            mask = tracker.track(v)
        out.append(iou(mask, r["object"]))
    return out


def test_fallback_propagates_the_prompt_around_the_object():
    ious = run_track(ObjectMaskTracker(MaskConfig(type="fallback")), pose_noise_m=0.003)
    assert min(ious) > 0.85, ious


def test_reprojection_alone_is_a_partial_seed_that_grabcut_completes():
    tracker = ObjectMaskTracker(MaskConfig(type="fallback", grabcut_iterations=0), accumulate=False)
    no_refine = run_track(tracker)
    refined = run_track(ObjectMaskTracker(MaskConfig(type="fallback"), accumulate=False))
    assert no_refine[3] < 0.6  # opposite view: the remembered half of the sphere covers part of it
    assert np.mean(refined) > np.mean(no_refine)


def test_sam2_path_prompts_the_decoder_with_reprojected_points(sam2_files):
    sam = Sam2Onnx(MaskConfig(type="sam2", encoder_path=str(sam2_files[0]), decoder_path=str(sam2_files[1])))
    ious = run_track(ObjectMaskTracker(MaskConfig(type="sam2"), sam=sam))
    assert min(ious) > 0.8, ious


def test_object_out_of_view_gives_an_empty_mask_and_bad_prompts_are_errors():
    cam = scene_camera()
    tracker = ObjectMaskTracker()
    v, r = sphere_view(cam, 0)
    with pytest.raises(DataError, match="before start"):
        tracker.track(v)
    with pytest.raises(DataError, match="outside"):
        tracker.start(v, (500.0, 3.0))
    ys, xs = np.nonzero(r["object"])
    tracker.start(v, (float(xs.mean()), float(ys.mean())))
    away = v.T_world_camera.copy()
    away[:3, :3] = away[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # turned around: object behind the camera
    v2 = type(v)(v.rgb, v.depth, cam, away)
    assert not tracker.track(v2).any()
