"""The loss of touch views: L1 depth with a smooth weight that falls off around the contact centre.

A touch view is depth-only (``TrainingView.depth_only``): its target is the touch-camera depth of the
contact patch, its valid mask the pixels the gel mesh covered, its ``depth_weight`` [H, W] a Gaussian
of the pixel distance to the contact centre (``contact_weight``). The loss is

    sum(w * valid * |d - t|) / sum(w * valid)

over pixels with a positive target (0, still connected to the graph, when there are none).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from nbs_edge.errors import DataError


def contact_weight(height: int, width: int, centre_uv: tuple[float, float] | None, sigma_px: float) -> Tensor:
    """[H, W] float32 exp(-r^2 / (2 sigma^2)), r = distance of the pixel centre (u + 0.5, v + 0.5) to
    ``centre_uv``; all ones without a centre."""
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        raise DataError(f"contact_weight: sigma_px must be positive, got {sigma_px}")
    if centre_uv is None:
        return torch.ones(height, width)
    u = torch.arange(width, dtype=torch.float64) + 0.5 - float(centre_uv[0])
    v = torch.arange(height, dtype=torch.float64) + 0.5 - float(centre_uv[1])
    r2 = u[None, :] ** 2 + v[:, None] ** 2
    return torch.exp(-r2 / (2.0 * sigma_px**2)).float()


def touch_depth_l1(depth: Tensor, target: Tensor, valid: Tensor | None, weight: Tensor | None) -> Tensor:
    """Weighted L1 (module docstring); depth, target, weight [H, W] float, valid [H, W] bool."""
    if depth.shape != target.shape:
        raise DataError(f"touch_depth_l1: depth {tuple(depth.shape)} and target {tuple(target.shape)} differ")
    mask = torch.isfinite(target) & (target > 0)
    if valid is not None:
        mask = mask & valid.bool()
    w = mask.to(depth.dtype) if weight is None else weight.to(depth.dtype) * mask.to(depth.dtype)
    total = w.sum()
    if float(total) <= 0:
        return depth.sum() * 0.0
    diff = (depth - torch.where(mask, target.to(depth.dtype), depth)).abs()
    return (w * diff).sum() / total
