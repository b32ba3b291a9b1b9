"""SSIM with precomputed target moments (the trainer's per-view cache) against the direct form."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from nbs_edge.geometry import PinholeCamera
from nbs_edge.splat import losses as L
from nbs_edge.splat.views import TrainingView


def _conv_ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Independent 2-D conv form: full 11x11 Gaussian window, 'valid' padding."""
    x = torch.arange(11, dtype=a.dtype) - 5
    g = torch.exp(-(x**2) / (2 * 1.5**2))
    g = g / g.sum()
    w = (g[:, None] * g[None, :]).expand(a.shape[-1], 1, 11, 11)
    C = a.shape[-1]

    def blur(t):
        return F.conv2d(t.permute(2, 0, 1)[None], w, groups=C)[0]

    mu_a, mu_b = blur(a), blur(b)
    s_aa, s_bb, s_ab = blur(a * a) - mu_a**2, blur(b * b) - mu_b**2, blur(a * b) - mu_a * mu_b
    m = ((2 * mu_a * mu_b + L._C1) * (2 * s_ab + L._C2)) / ((mu_a**2 + mu_b**2 + L._C1) * (s_aa + s_bb + L._C2))
    return m.mean()


def test_ssim_with_cached_target_matches_conv_form_and_gradient():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(37, 45, 3, generator=g, dtype=torch.float64).requires_grad_()
    b = torch.rand(37, 45, 3, generator=g, dtype=torch.float64)
    direct = L.ssim(a.detach(), b)
    cached = L.ssim(a, L.ssim_target(b))
    ref = _conv_ssim(a, b)
    assert float(direct) == pytest.approx(float(ref.detach()), abs=1e-12)
    assert float(cached.detach()) == pytest.approx(float(ref.detach()), abs=1e-12)
    (grad_cached,) = torch.autograd.grad(cached, a)
    (grad_ref,) = torch.autograd.grad(ref, a)
    torch.testing.assert_close(grad_cached, grad_ref, rtol=1e-9, atol=1e-12)


def test_ssim_rejects_mismatched_or_tiny_images():
    with pytest.raises(ValueError, match="equal"):
        L.ssim(torch.rand(20, 20, 3), L.ssim_target(torch.rand(20, 21, 3)))
    with pytest.raises(ValueError, match="at least 11"):
        L.ssim(torch.rand(8, 20, 3), torch.rand(8, 20, 3))


def test_training_view_caches_its_ssim_target():
    image = torch.rand(24, 32, 3, generator=torch.Generator().manual_seed(1))
    view = TrainingView(image, PinholeCamera.from_fov(32, 24, 60), np.eye(4))
    first = view.ssim_target()
    assert view.ssim_target() is first
    pred = torch.rand(24, 32, 3)
    assert float(L.ssim(pred, first)) == pytest.approx(float(L.ssim(pred, image)), abs=1e-7)
