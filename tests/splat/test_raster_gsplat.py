"""The CUDA backend (gsplat) against the reference on the same scene; skipped without a GPU + gsplat."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.splat.gsplat_backend import gsplat_available
from nbs_edge.splat.rasterize import rasterize

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not gsplat_available(), reason="needs CUDA and gsplat")]


def test_gsplat_matches_reference(scene_factory, camera_factory, rel_err):
    params = [p.cuda().requires_grad_(True) for p in scene_factory(300, seed=9, opacity=(0.05, 0.9))]
    cam = camera_factory(width=48, height=40)
    cam_gpu = type(cam)(cam.viewmat.cuda(), cam.K.cuda(), cam.width, cam.height)
    bg = torch.tensor([0.2, 0.4, 0.6])
    out = rasterize(*params, cam_gpu, background=bg.cuda(), render_normals=True, backend="auto")
    ref = rasterize(*[p.detach().cpu() for p in params], cam, background=bg, render_normals=True,
                    backend="reference")
    # radii are not compared: gsplat >= 1.5 tightens them with the opacity (fewer tiles, same image)
    assert out.visible.sum() > 0.8 * ref.visible.sum()
    for name in ("color", "depth", "alpha"):
        # alpha cap differs (gsplat 0.999 vs 0.99): opacities <= 0.9 keep the scenes comparable
        assert rel_err(getattr(out, name).cpu(), getattr(ref, name)) < 1e-3, name
    out.color.sum().backward()
    assert out.means2d.grad is not None and out.means2d.grad.shape == (300, 2)
    assert params[0].grad is not None and torch.isfinite(params[0].grad).all()
