"""The raster benchmark's scenes are realistic (tens of Gaussians over a pixel) and a case runs end to end."""

from __future__ import annotations

import math

import torch

from bench.raster import make_scene, run_case
from nbs_edge.splat.project import project_gaussians


def test_bench_scene_covers_each_pixel_with_tens_of_gaussians():
    params, cam = make_scene(2000, 64, 64)
    means, quats, scales, opacities, _ = params
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, 64, 64)
    ys, xs = torch.meshgrid(torch.arange(64) + 0.5, torch.arange(64) + 0.5, indexing="ij")
    pix = torch.stack((xs.reshape(-1), ys.reshape(-1)), -1)  # [P, 2]
    d = proj.means2d[None].detach() - pix[:, None]  # [P, N, 2]
    a, b, c = proj.conics.detach().unbind(-1)
    sigma = 0.5 * (a * d[..., 0] ** 2 + c * d[..., 1] ** 2) + b * d[..., 0] * d[..., 1]
    seen = ((opacities * torch.exp(-sigma)) >= 1 / 255) & proj.visible  # pairs above the alpha cut-off
    per_pixel = seen.sum(-1).float()
    assert 10 <= float(per_pixel.median()) <= 150
    assert float(per_pixel.min()) >= 3, "a pixel sees (almost) nothing"
    assert math.isclose(float(proj.visible.float().mean()), 1.0, abs_tol=0.05)


def test_run_case_reports_the_documented_fields():
    row = run_case(300, 32, 32, "kernel", runs=2, max_seconds=5.0)
    assert {"backend", "gaussians", "width", "height", "fwd_bwd_ms", "runs", "peak_rss_mb"} <= row.keys()
    assert row["backend"] == "kernel" and row["gaussians"] == 300 and row["runs"] == 2
    assert row["fwd_bwd_ms"] > 0 and row["peak_rss_mb"] > 50
