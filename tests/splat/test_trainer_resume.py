"""Checkpoint/resume is exact: 2k steps == k steps + save + load (fresh trainer) + k steps."""

from __future__ import annotations

import torch
from splat_train_utils import fast_config, one_torch_thread, perturbed_init, scene  # noqa: F401 (autouse fixture)

from nbs_edge.splat.model import PARAM_NAMES
from nbs_edge.splat.trainer import Trainer


def _trainer(gt, views):
    cfg, splat = fast_config(steps=40, warmup=4, every=5)
    return Trainer(perturbed_init(gt), views, cfg, splat, seed=7)


def test_resumed_run_continues_the_same_loss_curve(tmp_path):
    gt, views = scene(n=120, size=24, views=3, seed=2)
    k = 12
    straight = _trainer(gt, views)
    curve = [r.loss for r in straight.train(2 * k)]
    # densification, opacity reset and SH growth all happened inside the compared window
    assert straight.strategy.refinements >= 3 and straight.model.num_gaussians != 120

    first = _trainer(gt, views)
    head = [r.loss for r in first.train(k)]
    path = first.save_checkpoint(tmp_path / "ckpt.pt")
    resumed = _trainer(gt, views[:1])  # different views and state: everything comes from the file
    resumed.train(2)
    resumed.load_checkpoint(path)
    assert resumed.step_count == k and len(resumed.views) == 3
    tail = [r.loss for r in resumed.train(k)]

    torch.testing.assert_close(torch.tensor(head + tail), torch.tensor(curve), rtol=1e-5, atol=1e-7)
    for name in PARAM_NAMES:
        torch.testing.assert_close(resumed.model.params[name], straight.model.params[name], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(resumed.cameras.deltas, straight.cameras.deltas, rtol=1e-4, atol=1e-8)
    assert resumed.step_count == straight.step_count == 2 * k


def test_checkpoint_without_views_needs_matching_views(tmp_path):
    gt, views = scene(n=60, size=16, views=2, seed=3)
    t = _trainer(gt, views)
    t.train(3)
    path = t.save_checkpoint(tmp_path / "c.pt", include_views=False)
    other = _trainer(gt, views)
    other.load_checkpoint(path)
    assert other.step_count == 3
    assert torch.equal(other.model.params["means"], t.model.params["means"])
