"""bench.fewshot rows: targets and losses per row, the Dense-Depth global fit, pose noise and pose errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bench.fewshot import pose_error, summarise
from bench.fewshot_setup import METHODS, capture, dense_depth_target, train_config, training_views
from nbs_edge.geometry import axis_angle_to_matrix, make_pose


@pytest.fixture(scope="module")
def cap():
    return capture(100, quick=True, sims="v2", pose_noise=True)


def test_pose_noise_reaches_the_trainer_not_the_images(cap):
    errs = [pose_error(v.T_world_camera, T) for v, T in zip(cap.views, cap.true_poses, strict=True)]
    assert all(e[0] > 0 for e in errs) and np.mean([e[0] for e in errs]) < 20  # mm: the sim's 3 mm std
    clean = capture(100, quick=True, sims="v2", pose_noise=False)
    assert all(np.array_equal(v.T_world_camera, T) for v, T in zip(clean.views, clean.true_poses, strict=True))
    assert np.array_equal(clean.views[0].rgb, cap.views[0].rgb)  # same images, only the reported pose differs


def test_pose_error_closed_form():
    T = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, np.deg2rad(2.0)])), np.array([0.003, 0.004, 0.0]))
    dt, dr = pose_error(np.eye(4), T)
    assert dt == pytest.approx(5.0) and dr == pytest.approx(2.0)


def test_each_row_trains_on_its_own_target(cap):
    p0, v0 = cap.priors[0], cap.views[0]
    main = training_views("lift-mask-pearson", cap)[0]
    assert torch.equal(main.mono_depth, torch.from_numpy(p0.depth_global))  # the paper's Pearson target
    assert torch.equal(training_views("lift-mask-pearson-masktarget", cap)[0].mono_depth, torch.from_numpy(p0.depth))
    assert torch.equal(training_views("lift-sensor-mse", cap)[0].depth, torch.from_numpy(v0.depth))
    nv = training_views("lift-mask-mse+normals", cap)[0]
    assert torch.equal(nv.depth, torch.from_numpy(p0.depth)) and nv.normals is not None
    assert training_views("lift-mask-mse", cap)[0].normals is None
    cfgs = {m: train_config(m, 100) for m in METHODS}
    assert cfgs["no-depth"].losses.depth_mode == "none" and cfgs["pearson"].losses.depth_mode == "pearson"
    assert cfgs["lift-mask-mse+normals"].losses.normal > 0 and cfgs["lift-mask-mse"].losses.normal == 0
    assert cfgs["lift-mask-mse+normals+camera-opt"].camera_opt.enabled
    assert not any(cfgs[m].camera_opt.enabled for m in METHODS if "camera-opt" not in m)
    assert cfgs["dense-depth"].losses.depth_mode == "mse" and cfgs["dense-depth"].losses.depth_tv > 0


def test_dense_depth_target_is_the_global_fit_to_sparse_sensor_points(cap):
    v, p = cap.views[1], cap.priors[1]
    target = dense_depth_target(v, p, seed=100).astype(np.float64)
    d_mde = 1.0 / np.maximum(p.mono.astype(np.float64), 1e-6)
    valid = v.depth > 0
    A = np.stack([d_mde[valid], np.ones(valid.sum())], 1)
    (s, t), *_ = np.linalg.lstsq(A, target[valid], rcond=None)
    assert np.allclose(A @ [s, t], target[valid], atol=1e-5)  # an affine map of the mono depth, one per view
    assert np.median(np.abs(target[valid] - v.depth[valid])) < 0.05  # and close to the sensor where it reads
    assert np.array_equal(dense_depth_target(v, p, seed=100), dense_depth_target(v, p, seed=100))


def test_summary_rows_carry_pose_errors():
    runs = [{"method": "lift-mask-mse", "seed": s, "psnr": 20.0 + s, "ssim": 0.5, "d_abs": 0.1, "d_abs_o": 0.1,
             "pose_error_before": {"trans_mm": 5.0, "rot_deg": 0.4},
             "pose_error_after": {"trans_mm": 3.0 + s, "rot_deg": 0.2}} for s in (0, 1)]
    (row,) = summarise(runs)
    assert row["psnr"] == pytest.approx(20.5) and row["pose_after"]["trans_mm"] == pytest.approx(3.5)
    assert row["paper"]["psnr"] == pytest.approx(20.33)
