"""Metrics against skimage / numpy, the LPIPS hook, and evaluate() on a rendered scene."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity
from splat_train_utils import one_torch_thread, scene  # noqa: F401 (autouse fixture)

from nbs_edge.errors import DataError
from nbs_edge.splat import metrics as M


def _img(seed, shape=(24, 28, 3)):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed))


def test_psnr_matches_skimage_and_clamps():
    a, b = _img(0), _img(1)
    ref = peak_signal_noise_ratio(b.numpy(), a.numpy(), data_range=1.0)
    assert M.psnr(a, b) == pytest.approx(ref, rel=1e-5)
    over = a * 1.5 - 0.25  # out of range: clamped before comparing
    ref2 = peak_signal_noise_ratio(b.numpy(), np.clip(over.numpy(), 0, 1), data_range=1.0)
    assert M.psnr(over, b) == pytest.approx(ref2, rel=1e-5)
    assert M.psnr(a, a) == math.inf
    with pytest.raises(DataError):
        M.psnr(a, b[:5])


def test_ssim_metric_matches_skimage():
    a, b = _img(2), _img(3)
    ref = structural_similarity(a.numpy(), b.numpy(), gaussian_weights=True, sigma=1.5,
                                use_sample_covariance=False, data_range=1.0, channel_axis=-1)
    assert M.ssim_metric(a, b) == pytest.approx(ref, abs=2e-5)


def test_d_abs_and_d_abs_o():
    pred = 1 + _img(4, (10, 12))
    gt = 1 + _img(5, (10, 12))
    gt[:2] = 0
    mask = torch.zeros(10, 12)
    mask[4:8, 3:9] = 1
    p, g = pred.numpy(), gt.numpy()
    valid = g > 0
    assert M.d_abs(pred, gt) == pytest.approx(np.abs(p - g)[valid].mean(), rel=1e-6)
    inside = valid & (mask.numpy() > 0.5)
    assert M.d_abs_o(pred, gt, mask) == pytest.approx(np.abs(p - g)[inside].mean(), rel=1e-6)
    assert math.isnan(M.d_abs(pred, torch.zeros(10, 12)))


def test_lpips_skipped_without_weights(tmp_path):
    a, b = _img(6), _img(7)
    assert M.Lpips(None)(a, b) == "skipped"
    missing = M.Lpips(tmp_path / "nope.pt")
    assert missing(a, b) == "skipped" and "not found" in missing.reason


class _MeanAbs(torch.nn.Module):
    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return (x - y).abs().mean(dim=(1, 2, 3))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_lpips_hook_runs_a_local_torchscript_file(tmp_path):
    path = tmp_path / "lpips.pt"
    torch.jit.script(_MeanAbs()).save(str(path))
    a, b = _img(8), _img(9)
    scorer = M.Lpips(path)
    assert scorer.available
    # module sees [1, 3, H, W] images scaled to [-1, 1]
    assert scorer(a, b) == pytest.approx(float((2 * a - 2 * b).abs().mean()), rel=1e-5)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not torchscript")
    with pytest.raises(DataError):
        M.Lpips(bad)


def test_evaluate_perfect_model_and_degraded_model():
    gt, views = scene(n=150, size=24, views=2)
    res = M.evaluate(gt, views, backend="reference")
    assert res["views"] == 2 and res["lpips"] == "skipped" and res["lpips_note"]
    assert res["psnr"] > 45 and res["ssim"] > 0.99
    assert res["d_abs"] < 1e-4 and res["d_abs_o"] < 1e-4
    with torch.no_grad():
        gt.params["means"] += 0.03
    worse = M.evaluate(gt, views, backend="reference")
    assert worse["psnr"] < res["psnr"] - 10 and worse["d_abs"] > 1e-3
