"""Depth-only touch views: the weighted depth L1 against a per-pixel loop, the view's checks and its
round trip, and the trainer on a touch view (depth moves to the target, colours and camera untouched)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from splat_train_utils import one_torch_thread  # noqa: F401 (autouse fixture)

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, make_pose
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.touch_loss import contact_weight, touch_depth_l1
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView

S = 24


def loop_loss(d: np.ndarray, t: np.ndarray, valid: np.ndarray, w: np.ndarray) -> float:
    num = den = 0.0
    for v in range(d.shape[0]):
        for u in range(d.shape[1]):
            if valid[v, u] and t[v, u] > 0 and np.isfinite(t[v, u]):
                num += w[v, u] * abs(d[v, u] - t[v, u])
                den += w[v, u]
    return num / den if den > 0 else 0.0


def test_weighted_l1_matches_a_pixel_loop_with_its_gradient():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.3, 0.6, (S, S))
    t = rng.uniform(0.3, 0.6, (S, S))
    t[rng.random((S, S)) < 0.2] = 0.0  # no reading
    t[0, 0] = np.nan
    valid = rng.random((S, S)) < 0.7
    w = rng.uniform(0, 1, (S, S))
    pred = torch.tensor(d, requires_grad=True)
    loss = touch_depth_l1(pred, torch.tensor(t), torch.tensor(valid), torch.tensor(w))
    assert math.isclose(float(loss.detach()), loop_loss(d, t, valid, w), rel_tol=1e-12)
    loss.backward()
    mask = valid & (t > 0) & np.isfinite(t)
    expect = np.where(mask, w * np.sign(d - np.nan_to_num(t)), 0.0) / (w * mask).sum()
    np.testing.assert_allclose(pred.grad.numpy(), expect, atol=1e-12)


def test_weighted_l1_of_nothing_is_zero_and_connected():
    pred = torch.rand(S, S, requires_grad=True)
    loss = touch_depth_l1(pred, torch.zeros(S, S), None, None)
    assert float(loss.detach()) == 0.0 and loss.requires_grad
    with pytest.raises(DataError):
        touch_depth_l1(pred, torch.zeros(S, S + 1), None, None)


def test_contact_weight_is_a_gaussian_of_the_pixel_distance():
    w = contact_weight(8, 10, (3.5, 2.5), 2.0)
    assert w.shape == (8, 10) and float(w[2, 3]) == 1.0  # the pixel whose centre is the contact centre
    assert math.isclose(float(w[2, 6]), math.exp(-9 / 8), rel_tol=1e-6)  # 3 px to the right
    assert math.isclose(float(w[5, 7]), math.exp(-25 / 8), rel_tol=1e-6)  # (4, 3) px away
    assert torch.equal(contact_weight(4, 4, None, 2.0), torch.ones(4, 4))
    with pytest.raises(DataError):
        contact_weight(4, 4, (1, 1), 0.0)


def touch_view(target_z: float = 0.5, radius_px: float = 7.0, name: str = "touch-000") -> TrainingView:
    cam = PinholeCamera.from_fov(S, S, 45)
    v, u = np.mgrid[0:S, 0:S] + 0.5
    valid = np.hypot(u - S / 2, v - S / 2) <= radius_px
    depth = np.where(valid, target_z, 0.0).astype(np.float32)
    weight = contact_weight(S, S, (S / 2, S / 2), 5.0)
    return TrainingView(None, cam, make_pose(np.eye(3), (0, 0, 0)), depth=depth, valid_mask=valid,
                        depth_weight=weight, name=name)


def test_depth_only_view_checks_and_round_trip():
    v = touch_view()
    assert v.depth_only and v.image is None
    back = TrainingView.from_dict(v.to_dict())
    assert back.depth_only and back.name == "touch-000"
    for key in ("depth", "valid_mask", "depth_weight"):
        assert torch.equal(getattr(back, key), getattr(v, key)), key
    cam = v.camera
    with pytest.raises(DataError, match="needs a depth target"):
        TrainingView(None, cam, np.eye(4))
    with pytest.raises(DataError, match="no object_mask"):
        TrainingView(None, cam, np.eye(4), depth=np.ones((S, S)), object_mask=np.ones((S, S)))
    with pytest.raises(DataError, match="negative"):
        TrainingView(None, cam, np.eye(4), depth=np.ones((S, S)), depth_weight=-np.ones((S, S)))
    with pytest.raises(DataError, match="depth_weight must be"):
        TrainingView(None, cam, np.eye(4), depth=np.ones((S, S)), depth_weight=np.ones((S, S + 1)))
    with pytest.raises(DataError, match="depth-only"):
        TrainingView(np.zeros((S, S, 3)), cam, np.eye(4), depth_weight=np.ones((S, S)))


def plane_model(z: float = 0.56, n: int = 15, half: float = 0.16) -> Gaussians:
    """An n x n grid of flat Gaussians on the plane at depth z, |x|, |y| <= half (0.16: the touch camera's view)."""
    xs = np.linspace(-half, half, n)
    x, y = np.meshgrid(xs, xs)
    means = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], axis=1)
    scales = np.tile([0.02, 0.02, 0.002], (n * n, 1))
    colors = np.random.default_rng(1).uniform(0.2, 0.8, (n * n, 3))
    return Gaussians.create(torch.tensor(means), torch.tensor(scales), None, 0.9, torch.tensor(colors),
                            torch.full((n * n, 1), 2.0), sh_degree=0)


def test_trainer_fits_a_touch_view_by_depth_only():
    cfg = TrainConfig(steps=80)
    cfg.densify.enabled = False
    cfg.camera_opt.enabled = True  # still off for the touch view
    cfg.losses.touch_depth = 1.0
    cfg.lr.means = cfg.lr.means_final = 1e-2  # move the plane within a short test
    view = touch_view(target_z=0.54)
    t = Trainer(plane_model(), [view], cfg, SplatConfig(sh_degree=0), seed=0)
    colours = t.model.params["sh0"].detach().clone()
    first = t.step()
    assert set(first.terms) == {"touch_depth"}
    for _ in range(79):
        last = t.step()
    assert last.terms["touch_depth"] < 0.3 * first.terms["touch_depth"]
    with torch.no_grad():
        out = t.model.render(view.raster_camera, backend=t.backend)
    inside = view.valid_mask
    err = (out.depth_normalized - view.depth).abs()[inside]
    assert float(err.mean()) < 0.3 * 0.02  # started 2 cm off
    assert torch.equal(t.model.params["sh0"].detach(), colours)  # no colour gradient from a touch view
    assert float(t.cameras.deltas.detach().abs().max()) == 0.0  # no camera correction for it
    np.testing.assert_array_equal(t.refined_pose(0), view.T_world_camera)


def test_touch_views_survive_a_checkpoint(tmp_path):
    cfg = TrainConfig(steps=10)
    t = Trainer(plane_model(), [touch_view()], cfg, SplatConfig(sh_degree=0), seed=0)
    t.train(3)
    path = t.save_checkpoint(tmp_path / "c.pt")
    u = Trainer(plane_model(), [], cfg, SplatConfig(sh_degree=0), seed=0)
    u.load_checkpoint(path)
    assert len(u.views) == 1 and u.views[0].depth_only
    assert torch.equal(u.views[0].depth_weight, t.views[0].depth_weight)
    assert u.step().terms.keys() == {"touch_depth"}


def test_touch_view_steps_feed_the_densification_statistics():
    cfg = TrainConfig(steps=10)
    cfg.densify.warmup_steps = 100  # statistics only, no refinement yet
    t = Trainer(plane_model(half=0.6, n=25), [touch_view()], cfg, SplatConfig(sh_degree=0), seed=0)
    t.train(4)
    seen = t.strategy.count > 0
    assert 0 < int(seen.sum()) < t.model.num_gaussians  # the Gaussians in the touch camera's view
    assert float(t.strategy.grad2d[seen].sum()) > 0
