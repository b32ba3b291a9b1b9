"""The free-space regulariser: opacity decay of Gaussians that some training view sees through.

A Gaussian whose centre lies in front of a view's confident surface (``TrainingView.depth`` where
``depth_confidence`` > 0.5) by more than ``margin`` sits in space that view saw empty: a floater.
Each step such Gaussians lose a fraction ``rate`` of their opacity (``Trainer``, ``train.losses.floater_decay``).

The surface of a pixel is the nearest confident depth in its (2 radius + 1)^2 window, and every pixel
of the window must be confident: at silhouettes a Gaussian of the object that projects a pixel off
(pose noise, its own extent) onto the background is not taken for a floater. Views without a
confidence map take no part.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from nbs_edge.splat.views import TrainingView


def confident_surface(view: TrainingView, radius_px: int = 1) -> Tensor | None:
    """[H, W] z-depth (m) of the nearest confident surface in each pixel's window, 0 where any pixel of the
    window lacks confident depth; None for a view without depth or confidence."""
    if view.depth is None or view.depth_confidence is None:
        return None
    depth = torch.where((view.depth_confidence > 0.5) & (view.depth > 0), view.depth, torch.zeros_like(view.depth))
    if radius_px <= 0:
        return depth
    k = 2 * radius_px + 1
    missing = F.max_pool2d((depth <= 0).float()[None, None], k, 1, radius_px)[0, 0] > 0
    nearest = -F.max_pool2d(-depth[None, None], k, 1, radius_px)[0, 0]
    return torch.where(missing, torch.zeros_like(depth), nearest)


def free_space_mask(means: Tensor, views: Sequence[TrainingView], margin_m: float, radius_px: int = 1) -> Tensor:
    """Bool [N]: Gaussians whose centre ``means`` [N, 3] (world) lies in front of some view's confident
    surface by more than ``margin_m`` (z-depth along that view's axis)."""
    free = torch.zeros(means.shape[0], dtype=torch.bool)
    m = means.detach().float()
    for view in views:
        surface = confident_surface(view, radius_px)
        if surface is None:
            continue
        cam = view.raster_camera
        p = m @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
        z = p[:, 2]
        zs = z.clamp_min(1e-6)
        u = torch.floor(cam.K[0, 0] * p[:, 0] / zs + cam.K[0, 2])
        v = torch.floor(cam.K[1, 1] * p[:, 1] / zs + cam.K[1, 2])
        inside = (z > 1e-3) & (u >= 0) & (u < view.width) & (v >= 0) & (v < view.height)
        idx = torch.where(inside, v * view.width + u, torch.zeros_like(u)).long()
        d = surface.reshape(-1)[idx]
        free |= inside & (d > 0) & (z < d - margin_m)
    return free


def decay_opacities(opacity_logits: Tensor, mask: Tensor, rate: float) -> int:
    """Multiply the opacity of the Gaussians in ``mask`` [N] by (1 - rate), in place on their logits [N];
    returns how many were decayed."""
    n = int(mask.sum())
    if n == 0 or rate <= 0:
        return n
    with torch.no_grad():
        p = torch.sigmoid(opacity_logits[mask]) * (1.0 - rate)
        opacity_logits[mask] = torch.logit(p.clamp(1e-6, 1 - 1e-6))
    return n
