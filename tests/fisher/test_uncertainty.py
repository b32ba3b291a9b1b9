"""Uncertainty maps: per-Gaussian 1/(H_train + lambda) composited per pixel; PNG output."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain, ScoreWeights
from nbs_edge.fisher.uncertainty import gaussian_uncertainty, save_uncertainty_png, uncertainty_map
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.types import RasterCamera

P = 14


def _two_blobs() -> tuple[GaussianParams, RasterCamera]:
    means = torch.tensor([[-0.4, 0.0, 2.0], [0.4, 0.0, 2.0]], dtype=torch.float64)
    scales = torch.full((2, 3), 0.1, dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    params = GaussianParams(means, quats, scales, torch.tensor([0.8, 0.8], dtype=torch.float64),
                            torch.ones(2, 3, dtype=torch.float64))
    K = torch.tensor([[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]], dtype=torch.float64)
    return params, RasterCamera(viewmat=torch.eye(4, dtype=torch.float64), K=K, width=32, height=16)


def test_per_gaussian_uncertainty_formula():
    h = HTrain(2, P)
    h.depth[0] = 2.0
    w = ScoreWeights.preset("depth")
    u = gaussian_uncertainty(h, w, lam=0.5)
    torch.testing.assert_close(u, torch.tensor([P / 2.5, P / 0.5], dtype=torch.float64))
    torch.testing.assert_close(gaussian_uncertainty(h, w, lam=0.5, reduction="per_gaussian"),
                               torch.tensor([P / (2 * P + 0.5), P / 0.5], dtype=torch.float64))


def test_map_is_alpha_composited_uncertainty(tmp_path):
    params, cam = _two_blobs()
    h = HTrain(2, P)
    h.depth[0] = 100.0  # the left blob is well known, the right one never seen
    w = ScoreWeights.preset("depth")
    umap = uncertainty_map(params, h, cam, w, lam=1e-2, backend="reference")
    assert umap.shape == (16, 32)
    u = gaussian_uncertainty(h, w, lam=1e-2)
    expected = rasterize(params.means, params.quats, params.scales, params.opacities, u[:, None], cam,
                         backend="reference").color[..., 0]
    torch.testing.assert_close(umap, expected)
    left, right = umap[:, :16].max(), umap[:, 16:].max()
    assert float(right) > 1000 * float(left) > 0
    png = save_uncertainty_png(umap, tmp_path / "u.png")
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_row_mismatch_is_typed_error():
    from nbs_edge.errors import DataError

    params, cam = _two_blobs()
    with pytest.raises(DataError, match="rows"):
        uncertainty_map(params, HTrain(3, P), cam, ScoreWeights.preset("rgb"))
