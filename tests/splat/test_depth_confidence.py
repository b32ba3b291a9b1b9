"""The confidence-weighted metric depth term (hybrid mode) against explicit sums, and how the trainer uses it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from splat_train_utils import one_torch_thread, perturbed_init, scene  # noqa: F401 (autouse fixture)

from nbs_edge.config import DEPTH_MODE_WEIGHTS, LossConfig, SplatConfig, TrainConfig
from nbs_edge.errors import DataError
from nbs_edge.splat import losses as L
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView


def _maps(seed=0, h=9, w=11):
    g = torch.Generator().manual_seed(seed)
    pred = torch.rand(h, w, generator=g, dtype=torch.float64) + 0.5
    target = torch.rand(h, w, generator=g, dtype=torch.float64) + 0.5
    target[0, :4] = 0.0  # no target
    conf = torch.rand(h, w, generator=g, dtype=torch.float64)
    conf[2] = 0.0
    return pred, target, conf


@pytest.mark.parametrize("kind", ["mse", "l1"])
def test_confidence_loss_is_the_weighted_mean_over_valid_pixels(kind):
    pred, target, conf = _maps()
    mask = torch.ones_like(pred, dtype=torch.bool)
    mask[5, 5] = False
    num = den = 0.0
    for i in range(pred.shape[0]):
        for j in range(pred.shape[1]):
            if target[i, j] > 0 and mask[i, j]:
                e = float(pred[i, j] - target[i, j])
                num += float(conf[i, j]) * (e * e if kind == "mse" else abs(e))
                den += float(conf[i, j])
    got = L.confidence_depth_loss(pred, target, conf, mask, kind)
    assert float(got) == pytest.approx(num / den, rel=1e-12)
    p = pred.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: L.confidence_depth_loss(x, target, conf, mask, kind), (p,))


def test_confidence_loss_without_weight_is_zero_and_connected():
    pred, target, _ = _maps()
    p = pred.clone().requires_grad_(True)
    out = L.confidence_depth_loss(p, target, torch.zeros_like(pred))
    assert float(out.detach()) == 0.0
    out.backward()
    assert p.grad is not None and float(p.grad.abs().sum()) == 0.0
    with pytest.raises(ValueError, match="kind"):
        L.confidence_depth_loss(pred, target, torch.ones_like(pred), kind="huber")


def test_mode_weights_and_override():
    assert LossConfig(depth_mode="mse").depth_term_weight() == DEPTH_MODE_WEIGHTS["mse"] == 10.0
    assert LossConfig(depth_mode="pearson").depth_term_weight() == 0.1
    assert LossConfig(depth_mode="l1", depth_weight=3.0).depth_term_weight() == 3.0


def test_view_confidence_is_validated_and_survives_to_dict():
    img = np.zeros((4, 5, 3), np.float32)
    from nbs_edge.geometry import PinholeCamera

    cam = PinholeCamera.from_fov(5, 4, 60.0)
    conf = np.linspace(0, 1, 20, dtype=np.float32).reshape(4, 5)
    v = TrainingView(img, cam, np.eye(4), depth=np.ones((4, 5), np.float32), depth_confidence=conf)
    back = TrainingView.from_dict(v.to_dict())
    assert torch.equal(back.depth_confidence, torch.from_numpy(conf))
    with pytest.raises(DataError, match="depth_confidence"):
        TrainingView(img, cam, np.eye(4), depth_confidence=conf * 2)
    with pytest.raises(DataError, match="depth_confidence"):
        TrainingView(img, cam, np.eye(4), depth_confidence=conf[:3])


@pytest.fixture(scope="module")
def small_scene():
    return scene(n=80, size=16, views=3, seed=7)


def _trainer(small_scene, mode, confidence, **loss):
    gt, views = small_scene
    cfg = TrainConfig(steps=10)
    cfg.losses = LossConfig(depth_mode=mode, normal=0.0, mask_bce=0.0, **loss)
    cfg.densify.enabled = False
    cfg.camera_opt.enabled = False
    shifted = [dataclasses.replace(v, depth=v.depth + 0.05, mono_depth=v.depth,
                                   depth_confidence=confidence(v)) for v in views]
    return Trainer(perturbed_init(gt), shifted, cfg, SplatConfig(torch_threads=1), seed=3)


def test_hybrid_adds_the_weighted_metric_term(small_scene):
    """hybrid = Pearson (against mono_depth) + hybrid_metric_weight x confidence-weighted MSE (against depth)."""
    t = _trainer(small_scene, "hybrid", lambda v: (v.depth > 0).float())
    view = t.views[t._order[-1]]
    with torch.no_grad():
        out = t.model.render(view.raster_camera, 0, torch.zeros(4), extras=True, backend=t.backend)
    r = t.step()
    d = out.depth_normalized
    assert r.terms["depth"] == pytest.approx(0.1 * float(L.pearson_depth_loss(d, view.mono_depth)), rel=1e-4)
    confident = view.depth_confidence > 0  # the object's pixels; the shifted background (0.05 m) has none
    assert 0 < int(confident.sum()) < confident.numel()
    assert r.terms["depth_metric"] == pytest.approx(10.0 * float(L.depth_mse_loss(d, view.depth, confident)),
                                                    rel=1e-4)


def test_hybrid_with_an_empty_confidence_map_trains_as_pearson(small_scene):
    a = _trainer(small_scene, "hybrid", lambda v: torch.zeros_like(v.depth))
    b = _trainer(small_scene, "pearson", lambda v: None)
    for _ in range(3):
        ra, rb = a.step(), b.step()
        assert ra.terms["depth_metric"] == 0.0 and "depth_metric" not in rb.terms
    for name, p in a.model.params.items():
        assert torch.equal(p, b.model.params[name]), name
