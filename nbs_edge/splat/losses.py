"""Training losses of the NBS pipeline (NBS_PIPELINE.md), each a small pure function.

Images are ``[H, W, C]`` float tensors, depth maps ``[H, W]`` float metres (0 = no reading),
masks ``[H, W]`` bool. Every loss returns a scalar tensor and is differentiable in its first argument.
A loss over an empty set of valid pixels is 0 (still connected to the graph), never NaN.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
_C1 = 0.01**2  # (K1 * data_range)^2, data range 1
_C2 = 0.03**2


def _masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of ``values`` [H, W, ...] over pixels where ``mask`` [H, W] is true (0 if none)."""
    if mask is None:
        return values.mean()
    m = mask.to(values.dtype)
    while m.dim() < values.dim():
        m = m.unsqueeze(-1)
    m = m.expand_as(values)
    return (values * m).sum() / m.sum().clamp_min(1.0)


def l1_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean absolute error; pred/target [H, W, C] (or [H, W]), optional mask [H, W]."""
    return _masked_mean((pred - target).abs(), mask)


# --------------------------------------------------------------------------- SSIM


@lru_cache(maxsize=32)
def _window_band(n: int, device: str, dtype: torch.dtype) -> Tensor:
    """[n - 10, n] banded matrix whose row i holds the normalised 11-tap Gaussian (sigma 1.5) at
    columns i..i+10: ``band @ x`` is the 'valid' 1-D Gaussian filter of x along its first axis."""
    if n < SSIM_WINDOW:
        raise ValueError(f"ssim: images must be at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels, got a side of {n}")
    x = torch.arange(SSIM_WINDOW, dtype=torch.float64) - SSIM_WINDOW // 2
    g = torch.exp(-(x**2) / (2 * SSIM_SIGMA**2))
    g = g / g.sum()
    band = torch.zeros(n - SSIM_WINDOW + 1, n, dtype=torch.float64)
    rows = torch.arange(n - SSIM_WINDOW + 1)
    for k in range(SSIM_WINDOW):
        band[rows, rows + k] = g[k]
    return band.to(device=device, dtype=dtype)


def _window_mean(stack: Tensor) -> Tensor:
    """11x11 Gaussian-weighted 'valid' local means of ``stack`` [M, H, W] -> [M, H-10, W-10]
    (separable: one banded matmul per axis)."""
    H, W = stack.shape[-2:]
    dev, dt = str(stack.device), stack.dtype
    return _window_band(H, dev, dt) @ stack @ _window_band(W, dev, dt).transpose(0, 1)


class SsimTarget(NamedTuple):
    """Per-target SSIM constants (computed once per training view by ``ssim_target``)."""

    y: Tensor  # [C, H, W] target, channels first
    mu_y: Tensor  # [C, H-10, W-10] local means
    var_y: Tensor  # [C, H-10, W-10] local variances


def ssim_target(img2: Tensor) -> SsimTarget:
    """The target-only SSIM moments of ``img2`` [H, W, C] (constant per view: cache and reuse)."""
    if img2.dim() != 3:
        raise ValueError(f"ssim: images must be [H, W, C], got {tuple(img2.shape)}")
    y = img2.permute(2, 0, 1)
    C = y.shape[0]
    mu_y, e_yy = _window_mean(torch.cat([y, y * y], dim=0)).split(C, dim=0)
    return SsimTarget(y, mu_y, e_yy - mu_y * mu_y)


def ssim_map(img1: Tensor, img2: Tensor | SsimTarget) -> Tensor:
    """Per-pixel SSIM [H-10, W-10, C] of images [H, W, C] in [0, 1] ('valid' windows only).

    Matches ``skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=1)``, which also discards the 5-pixel border.
    ``img2`` may be given as its precomputed ``ssim_target(img2)``.
    """
    target = img2 if isinstance(img2, SsimTarget) else None
    shape2 = tuple(target.y.permute(1, 2, 0).shape) if target is not None else tuple(img2.shape)
    if tuple(img1.shape) != shape2 or img1.dim() != 3:
        raise ValueError(f"ssim: images must be equal [H, W, C], got {tuple(img1.shape)} and {shape2}")
    if target is None:
        target = ssim_target(img2)
    C = img1.shape[-1]
    x = img1.permute(2, 0, 1)
    y = target.y.to(img1.dtype)
    mu_x, e_xx, e_xy = _window_mean(torch.cat([x, x * x, x * y], dim=0)).split(C, dim=0)
    mu_y, var_y = target.mu_y.to(img1.dtype), target.var_y.to(img1.dtype)
    mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
    num = (2 * mu_xy + _C1) * (2 * (e_xy - mu_xy) + _C2)
    den = (mu_xx + mu_yy + _C1) * ((e_xx - mu_xx) + var_y + _C2)
    return (num / den).permute(1, 2, 0)


def ssim(img1: Tensor, img2: Tensor | SsimTarget) -> Tensor:
    """Mean SSIM of images [H, W, C] (11x11 Gaussian window, sigma 1.5, data range 1); ``img2``
    may be a precomputed ``ssim_target``."""
    return ssim_map(img1, img2).mean()


def rgb_loss(pred: Tensor, target: Tensor, l1_weight: float = 0.8, ssim_weight: float = 0.2) -> Tensor:
    """The 3DGS photometric loss ``0.8 * L1 + 0.2 * (1 - SSIM)`` on [H, W, 3] images."""
    loss = l1_weight * l1_loss(pred, target)
    if ssim_weight > 0:
        loss = loss + ssim_weight * (1.0 - ssim(pred, target))
    return loss


# --------------------------------------------------------------------------- depth


def depth_valid(target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Pixels [H, W] with a finite, positive target depth (and inside ``mask`` if given)."""
    valid = torch.isfinite(target) & (target > 0)
    return valid if mask is None else valid & mask.bool()


def depth_l1_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean |pred - target| over valid target pixels; depth maps [H, W]."""
    valid = depth_valid(target, mask)
    return _masked_mean((pred - torch.where(valid, target, pred)).abs(), valid)


def depth_mse_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean (pred - target)^2 over valid target pixels; depth maps [H, W]."""
    valid = depth_valid(target, mask)
    return _masked_mean((pred - torch.where(valid, target, pred)) ** 2, valid)


def pearson_depth_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None, eps: float = 1e-8) -> Tensor:
    """Relative depth loss ``1 - corr(pred, target)`` over valid target pixels; depth maps [H, W]."""
    valid = depth_valid(target, mask)
    n = valid.sum()
    if int(n) < 2:
        return pred.sum() * 0.0
    p = pred[valid]
    t = target[valid]
    p = p - p.mean()
    t = t - t.mean()
    corr = (p * t).sum() / (torch.sqrt((p * p).sum() * (t * t).sum()) + eps)
    return 1.0 - corr


def confidence_depth_loss(pred: Tensor, target: Tensor, confidence: Tensor, mask: Tensor | None = None,
                          kind: str = "mse") -> Tensor:
    """Confidence-weighted metric depth loss ``sum(c e) / sum(c)`` over valid target pixels, e = (pred - target)^2
    (``kind="mse"``) or |pred - target| (``"l1"``); depth maps and confidence [H, W] (c in [0, 1]). 0 (still
    connected) where no valid pixel has confidence."""
    if kind not in ("mse", "l1"):
        raise ValueError(f"confidence_depth_loss: kind must be 'mse' or 'l1', got {kind!r}")
    valid = depth_valid(target, mask)
    c = torch.where(valid, confidence.to(pred.dtype), torch.zeros_like(pred))
    diff = pred - torch.where(valid, target, pred)
    err = diff * diff if kind == "mse" else diff.abs()
    return (c * err).sum() / c.sum().clamp_min(1e-12) if bool(c.sum() > 0) else pred.sum() * 0.0


def depth_tv_loss(depth: Tensor) -> Tensor:
    """Total variation: mean |horizontal difference| + mean |vertical difference| of a [H, W] map."""
    dx = (depth[:, 1:] - depth[:, :-1]).abs()
    dy = (depth[1:, :] - depth[:-1, :]).abs()
    tx = dx.mean() if dx.numel() else depth.sum() * 0.0
    ty = dy.mean() if dy.numel() else depth.sum() * 0.0
    return tx + ty


# --------------------------------------------------------------------------- Gaussian shape regularisers


def scale_ratio_loss(scales: Tensor, ratio: float = 2.5) -> Tensor:
    """PhysGaussian anisotropy regulariser ``mean(max(s_max / s_min, r) - r)``; scales [N, 3] activated."""
    if scales.shape[0] == 0:
        return scales.sum() * 0.0
    smax = scales.amax(dim=-1)
    smin = scales.amin(dim=-1).clamp_min(1e-12)
    return (torch.clamp_min(smax / smin, ratio) - ratio).mean()


def flatten_loss(scales: Tensor) -> Tensor:
    """DN-Splatter flattening term ``mean(min scale)``; scales [N, 3] activated."""
    if scales.shape[0] == 0:
        return scales.sum() * 0.0
    return scales.amin(dim=-1).mean()


# --------------------------------------------------------------------------- normals


def backproject(depth: Tensor, K: Tensor) -> Tensor:
    """Depth [H, W] (z, metres) to camera-frame points [H, W, 3]; pixel centres at +0.5."""
    H, W = depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u = torch.arange(W, device=depth.device, dtype=depth.dtype) + 0.5
    v = torch.arange(H, device=depth.device, dtype=depth.dtype) + 0.5
    x = (u[None, :] - cx) / fx * depth
    y = (v[:, None] - cy) / fy * depth
    return torch.stack([x, y, depth], dim=-1)


def normals_from_depth(depth: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Camera-frame unit normals [H, W, 3] of a depth map [H, W] and their validity [H, W].

    Back-projects with ``K`` [3, 3], takes central differences of horizontal and vertical neighbours
    and their cross product, oriented to face the camera (n . p < 0). Border pixels and pixels with
    a missing (<= 0) neighbour are invalid (normal 0).
    """
    H, W = depth.shape
    normals = torch.zeros(H, W, 3, device=depth.device, dtype=depth.dtype)
    valid = torch.zeros(H, W, dtype=torch.bool, device=depth.device)
    if H < 3 or W < 3:
        return normals, valid
    K = K.to(device=depth.device, dtype=depth.dtype)
    p = backproject(depth, K)
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    n = torch.cross(dy, dx, dim=-1)
    centre = p[1:-1, 1:-1]
    flip = (n * centre).sum(-1, keepdim=True) > 0
    n = torch.where(flip, -n, n)
    norm = n.norm(dim=-1, keepdim=True)
    pos = depth > 0
    ok = (pos[1:-1, 1:-1] & pos[1:-1, 2:] & pos[1:-1, :-2] & pos[2:, 1:-1] & pos[:-2, 1:-1]
          & (norm[..., 0] > 1e-12) & torch.isfinite(norm[..., 0]))
    normals[1:-1, 1:-1] = torch.where(ok[..., None], n / norm.clamp_min(1e-12), torch.zeros_like(n))
    valid[1:-1, 1:-1] = ok
    return normals, valid


def normal_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """L1 + angular (1 - cos) between normal maps [H, W, 3] over ``mask`` [H, W] pixels."""
    l1 = (pred - target).abs().sum(-1)
    cos = (pred * target).sum(-1)
    return _masked_mean(l1 + (1.0 - cos), mask)


# --------------------------------------------------------------------------- object mask


def mask_bce_loss(logits: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Binary cross-entropy of a rendered mask-logit channel [H, W] against a {0,1} mask [H, W]."""
    per_pixel = F.binary_cross_entropy_with_logits(logits, target.to(logits.dtype), reduction="none")
    return _masked_mean(per_pixel, valid)

