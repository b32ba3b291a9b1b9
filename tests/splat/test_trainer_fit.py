"""Training fits a small synthetic scene: held-out PSNR rises by a clear margin over the initialisation."""

from __future__ import annotations

from splat_train_utils import one_torch_thread, perturbed_init, scene  # noqa: F401 (autouse fixture)

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.splat.trainer import Trainer


def test_fitting_four_views_raises_held_out_psnr():
    gt, views = scene(n=300, size=32, views=6, seed=0)
    train, held_out = views[:4], views[4:]
    cfg = TrainConfig(steps=120)
    cfg.densify.warmup_steps = 40
    cfg.densify.every = 40
    trainer = Trainer(perturbed_init(gt), train, cfg, SplatConfig(sh_degree=1, sh_increase_every=60, torch_threads=1))
    before = trainer.evaluate(held_out)
    results = trainer.train(120)
    after = trainer.evaluate(held_out)
    # measured: 17.45 dB -> 22.71 dB (+5.3 dB), SSIM 0.33 -> 0.69 after 120 steps; assert +3 dB
    assert after["psnr"] > before["psnr"] + 3.0, (before["psnr"], after["psnr"])
    assert after["ssim"] > before["ssim"]
    assert results[-1].num_gaussians > 300  # densification grew the model
    first = sum(r.loss for r in results[:10]) / 10
    last = sum(r.loss for r in results[-10:]) / 10
    assert last < 0.8 * first
