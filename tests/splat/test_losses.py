"""Losses against independent references (skimage, numpy, closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity
from splat_train_utils import one_torch_thread  # noqa: F401 (autouse fixture)

from nbs_edge.geometry import PinholeCamera
from nbs_edge.splat import losses as L


def _rand(*shape, seed=0):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("shape", [(40, 50, 3), (23, 31, 1), (16, 16, 4)])
def test_ssim_matches_skimage(shape):
    a = _rand(*shape, seed=1)
    b = (a + 0.2 * _rand(*shape, seed=2) - 0.1).clamp(0, 1)
    ref = structural_similarity(a.numpy().astype(np.float64), b.numpy().astype(np.float64), gaussian_weights=True,
                                sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1)
    assert float(L.ssim(a.double(), b.double())) == pytest.approx(ref, abs=1e-10)
    assert float(L.ssim(a, b)) == pytest.approx(ref, abs=2e-5)
    assert float(L.ssim(a, a)) == pytest.approx(1.0, abs=1e-5)


def test_ssim_gradient_and_rgb_loss():
    a = _rand(20, 20, 3, seed=3).requires_grad_()
    b = _rand(20, 20, 3, seed=4)
    loss = L.rgb_loss(a, b)
    expected = 0.8 * (a - b).abs().mean() + 0.2 * (1 - L.ssim(a, b))
    assert float(loss.detach()) == pytest.approx(float(expected.detach()), rel=1e-6)
    loss.backward()
    assert a.grad is not None and torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_l1_with_mask():
    a, b = _rand(8, 9, 3, seed=5), _rand(8, 9, 3, seed=6)
    m = _rand(8, 9, seed=7) > 0.5
    ref = np.abs(a.numpy() - b.numpy())[m.numpy()].mean()
    assert float(L.l1_loss(a, b, m)) == pytest.approx(ref, rel=1e-6)


def test_depth_losses_on_valid_pixels():
    pred = 1 + _rand(12, 10, seed=8)
    target = 1 + _rand(12, 10, seed=9)
    target[:3] = 0  # no reading
    target[5, 5] = float("nan")
    p, t = pred.numpy(), target.numpy()
    valid = np.isfinite(t) & (t > 0)
    assert float(L.depth_mse_loss(pred, target)) == pytest.approx(((p - t)[valid] ** 2).mean(), rel=1e-6)
    assert float(L.depth_l1_loss(pred, target)) == pytest.approx(np.abs(p - t)[valid].mean(), rel=1e-6)
    mask = torch.zeros(12, 10, dtype=torch.bool)
    mask[6:] = True
    v2 = valid & mask.numpy()
    assert float(L.depth_l1_loss(pred, target, mask)) == pytest.approx(np.abs(p - t)[v2].mean(), rel=1e-6)
    # gradient flows only through valid pixels and is finite despite the NaN target
    pred.requires_grad_()
    L.depth_mse_loss(pred, target).backward()
    assert torch.isfinite(pred.grad).all()
    assert float(pred.grad[:3].abs().sum()) == 0 and float(pred.grad[5, 5]) == 0


def test_pearson_matches_numpy_corrcoef():
    pred = _rand(15, 17, seed=10)
    target = 0.5 + 2 * pred + 0.3 * _rand(15, 17, seed=11)
    target[0] = 0
    valid = (target > 0).numpy()
    ref = 1 - np.corrcoef(pred.numpy()[valid], target.numpy()[valid])[0, 1]
    assert float(L.pearson_depth_loss(pred, target)) == pytest.approx(ref, abs=1e-5)
    # invariant to scale and shift of the target: a relative loss
    assert float(L.pearson_depth_loss(pred, 3 * target.clamp_min(0) + 1 * (target > 0))) == pytest.approx(
        ref, abs=1e-5)
    assert float(L.pearson_depth_loss(pred, torch.zeros(15, 17))) == 0.0


def test_depth_tv_matches_numpy():
    d = _rand(9, 11, seed=12)
    x = d.numpy()
    ref = np.abs(np.diff(x, axis=1)).mean() + np.abs(np.diff(x, axis=0)).mean()
    assert float(L.depth_tv_loss(d)) == pytest.approx(ref, rel=1e-6)
    assert float(L.depth_tv_loss(torch.ones(5, 5))) == 0.0


def test_scale_ratio_and_flatten_brute_force():
    s = 0.01 + _rand(50, 3, seed=13)
    s[0] = torch.tensor([1.0, 0.1, 0.5])  # ratio 10
    ref = np.mean([max(max(r) / min(r), 2.5) - 2.5 for r in s.numpy().tolist()])
    assert float(L.scale_ratio_loss(s, 2.5)) == pytest.approx(ref, rel=1e-5)
    assert float(L.scale_ratio_loss(torch.ones(4, 3))) == 0.0
    assert float(L.flatten_loss(s)) == pytest.approx(s.numpy().min(axis=1).mean(), rel=1e-6)
    assert float(L.scale_ratio_loss(torch.zeros(0, 3))) == 0.0


def _intrinsics(w=40, h=30):
    cam = PinholeCamera(w, h, 35.0, 33.0, 19.3, 15.8)
    return cam, torch.tensor(cam.K, dtype=torch.float64)


def test_normals_of_a_tilted_plane_are_analytic():
    cam, K = _intrinsics()
    n_true = np.array([0.3, -0.4, -1.0])
    n_true /= np.linalg.norm(n_true)
    # plane n . p = d with d < 0 (camera on the side the normal points to): z along each pixel ray
    d = -1.5
    rays = cam.unproject(cam.pixel_grid(), np.ones((cam.height, cam.width)))  # z = 1 rays
    z = d / (rays @ n_true)
    normals, valid = L.normals_from_depth(torch.from_numpy(z), K)
    assert valid[1:-1, 1:-1].all() and not valid[0].any() and not valid[:, -1].any()
    err = (normals[1:-1, 1:-1] - torch.from_numpy(n_true)).abs().max()
    assert float(err) < 1e-9


def test_normals_of_a_sphere_are_radial():
    cam, K = _intrinsics(64, 64)
    c, r = np.array([0.05, -0.02, 2.0]), 0.8
    rays = cam.unproject(cam.pixel_grid(), np.ones((cam.height, cam.width)))
    # nearest ray-sphere intersection t (z-depth = t since rays have z = 1)
    a = (rays * rays).sum(-1)
    b = -2 * rays @ c
    disc = b * b - 4 * a * (c @ c - r * r)
    hit = disc > 0
    z = np.where(hit, (-b - np.sqrt(np.where(hit, disc, 0))) / (2 * a), 0.0)
    normals, valid = L.normals_from_depth(torch.from_numpy(z), K)
    p = rays * z[..., None]
    expected = (p - c) / r
    inner = valid.numpy()
    # away from the silhouette (grazing rim), central differences agree with the radial normal
    rim = np.arccos(np.clip(-(expected * rays / np.linalg.norm(rays, axis=-1, keepdims=True)).sum(-1), -1, 1))
    core = inner & (rim < np.deg2rad(60))
    assert core.sum() > 300
    cos = (normals.numpy() * expected).sum(-1)[core]
    assert cos.min() > 0.9995
    assert not valid.numpy()[~hit].any()


def test_normal_loss_values():
    a = torch.zeros(4, 4, 3)
    a[..., 2] = -1
    assert float(L.normal_loss(a, a)) == pytest.approx(0.0, abs=1e-7)
    b = torch.zeros(4, 4, 3)
    b[..., 0] = 1  # orthogonal: L1 = 2, angular = 1
    assert float(L.normal_loss(a, b)) == pytest.approx(3.0)
    mask = torch.zeros(4, 4, dtype=torch.bool)
    mask[0, 0] = True
    c = a.clone()
    c[1:, :] = b[1:, :]
    assert float(L.normal_loss(c, a, mask)) == pytest.approx(0.0, abs=1e-7)


def test_mask_bce_matches_formula():
    logits = 4 * (_rand(10, 10, seed=14) - 0.5)
    target = (_rand(10, 10, seed=15) > 0.5).float()
    p = 1 / (1 + np.exp(-logits.numpy().astype(np.float64)))
    t = target.numpy()
    ref = -(t * np.log(p) + (1 - t) * np.log(1 - p)).mean()
    assert float(L.mask_bce_loss(logits, target)) == pytest.approx(ref, rel=1e-5)
    valid = torch.zeros(10, 10, dtype=torch.bool)
    assert float(L.mask_bce_loss(logits, target, valid)) == 0.0
