"""Report figures are real PNGs with content, metrics.json is valid JSON with non-finite values nulled."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from nbs_edge.supervisor.figures import (
    plot_image_grid,
    plot_training_curves,
    plot_views_on_sphere,
    write_metrics,
)


def non_blank(path) -> bool:
    img = np.asarray(Image.open(path).convert("L"), dtype=float)
    return img.std() > 1.0 and img.shape[0] > 100


def test_metrics_json(tmp_path):
    p = write_metrics(tmp_path / "metrics.json", {"psnr": np.float32(21.5), "bad": float("nan"), "views": np.int64(8),
                                                  "nested": {"x": [1.0, float("inf")]}})
    data = json.loads(p.read_text())
    assert data == {"psnr": 21.5, "bad": None, "views": 8, "nested": {"x": [1.0, None]}}


def test_figures(tmp_path):
    hist = [{"step": s, "loss": 1.0 / (s + 1), "gaussians": 1000 + s} for s in range(0, 200, 5)]
    assert non_blank(plot_training_curves(hist, [50, 120], tmp_path / "curves.png"))
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(10, 3))
    assert non_blank(plot_views_on_sphere([0, 0, 0], pts[:4], pts[4:7], pts[7:], tmp_path / "views.png"))
    imgs = [rng.random((12, 16, 3)), rng.random((12, 16))]
    assert non_blank(plot_image_grid([imgs, imgs], ["render", "gt"], tmp_path / "grid.png", ["rgb", "depth"]))
