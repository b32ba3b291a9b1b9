"""The fused native image losses (fused_losses.image_losses) against the torch reference losses in float64: every
term and its gradient w.r.t. the rendered RGB and depth, with masks, invalid depth readings and each depth mode."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat import fused_losses, kernel
from nbs_edge.splat import losses as L
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")
TOL = 1e-5


def _images(H=37, W=29, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb, target = torch.rand(H, W, 3, generator=g), torch.rand(H, W, 3, generator=g)
    depth = 1.0 + torch.rand(H, W, generator=g)
    depth_target = 0.5 * depth + 0.3 * torch.rand(H, W, generator=g)
    depth_target[:5] = 0.0  # no reading
    depth_target[7, :4] = float("nan")
    valid = torch.rand(H, W, generator=g) > 0.2
    return rgb, target, valid, depth, depth_target


def _extras(H=37, W=29, seed=1):
    """(normals, normal target, normal mask, mask logit, mask target)"""
    g = torch.Generator().manual_seed(seed)
    n = torch.nn.functional.normalize(torch.randn(H, W, 3, generator=g), dim=-1)
    nt = torch.nn.functional.normalize(torch.randn(H, W, 3, generator=g), dim=-1)
    return n, nt, torch.rand(H, W, generator=g) > 0.4, 3 * torch.randn(H, W, generator=g), (torch.rand(H, W, generator=g) > 0.5).float()


def _reference(rgb, target, valid, depth, depth_target, mode, normals, nt, nmask, logit, mtarget):
    ref = {"l1": L.l1_loss(rgb, target, valid), "ssim": L.ssim(rgb, target), "depth_tv": L.depth_tv_loss(depth),
           "normal": L.normal_loss(normals, nt, nmask), "mask_bce": L.mask_bce_loss(logit, mtarget, valid)}
    fn = {"pearson": L.pearson_depth_loss, "mse": L.depth_mse_loss, "l1": L.depth_l1_loss}[mode]
    ref["depth"] = fn(depth, depth_target, valid)
    return ref


@pytest.mark.parametrize("mode", ["pearson", "mse", "l1"])
def test_terms_and_gradients_match_the_torch_losses(mode, rel_err):
    with one_thread():
        for name in fused_losses.TERMS:
            results = []
            for fused, dt in ((True, torch.float32), (False, torch.float64)):
                rgb, target, valid, depth, depth_target = _images()
                normals, nt, nmask, logit, mtarget = _extras()
                rgb, depth = rgb.to(dt).requires_grad_(True), depth.to(dt).requires_grad_(True)
                normals, logit = normals.to(dt).requires_grad_(True), logit.to(dt).requires_grad_(True)
                target, depth_target, nt, mtarget = target.to(dt), depth_target.to(dt), nt.to(dt), mtarget.to(dt)
                if fused:
                    terms = fused_losses.image_losses(rgb, target, valid, depth, depth_target, mode, valid, normals,
                                                      nt, nmask, logit, mtarget)
                else:
                    terms = _reference(rgb, target, valid, depth, depth_target, mode, normals, nt, nmask, logit,
                                       mtarget)
                terms[name].backward()
                results.append((terms[name].detach(), rgb.grad, depth.grad, normals.grad, logit.grad))
            (v, *grads), (rv, *ref_grads) = results
            assert abs(float(v) - float(rv)) <= TOL * max(1.0, abs(float(rv))), (name, float(v), float(rv))
            for a, b in zip(grads, ref_grads, strict=True):
                if b is None:
                    assert a is None or not bool(a.any()), name
                    continue
                assert float(b.abs().max()) > 0, name
                assert rel_err(a, b) <= TOL, (name, rel_err(a, b))


def test_empty_valid_set_and_bad_shapes():
    rgb, target, valid, depth, depth_target = _images(16, 16)
    terms = fused_losses.image_losses(rgb, target, valid, depth, torch.zeros(16, 16), "pearson")
    assert float(terms["depth"]) == 0.0
    with pytest.raises(DataError, match="depth_mode"):
        fused_losses.image_losses(rgb, target, valid, depth, depth_target, "huber")
    with pytest.raises(DataError, match="depth"):
        fused_losses.image_losses(rgb, target, valid, depth[:3], depth_target, "mse")


def test_trainer_terms_are_the_same_with_and_without_the_fused_pass(monkeypatch):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from splat_train_utils import fast_config, perturbed_init, scene

    from nbs_edge.splat.trainer import Trainer

    with one_thread():
        gt, views = scene(n=120, size=24, views=2, seed=4)
        cfg, splat = fast_config()
        trainer = Trainer(perturbed_init(gt), views, cfg, splat)
        view = trainer.views[0]
        out = trainer.model.render(view.raster_camera, 1, trainer._background(), normals=True)
        fused = trainer._losses(view, 0, out, 1)
        monkeypatch.setattr(fused_losses, "available", lambda rgb: False)
        plain = trainer._losses(view, 0, out, 1)
    assert set(fused) == set(plain) and {"rgb_l1", "ssim", "depth", "depth_tv", "normal", "mask_bce"} <= set(fused)
    for name in fused:
        assert abs(float(fused[name]) - float(plain[name])) <= 1e-5 * max(1.0, abs(float(plain[name]))), name
