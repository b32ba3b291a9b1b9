"""Data passed to and from the rasterizer backends (shared by kernel, reference and gsplat).

Conventions (gsplat's): ``viewmat`` is T_camera_world (world -> OpenCV camera), ``K`` the pinhole
matrix with pixel centres at +0.5, scales and opacities *activated* (exp / sigmoid already applied),
quaternions (w, x, y, z) as in gsplat, any number of colour channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class RasterCamera:
    """One pinhole view for rendering. ``viewmat`` may require grad (camera optimisation)."""

    viewmat: Tensor  # [4, 4] T_camera_world, float32
    K: Tensor  # [3, 3]
    width: int
    height: int
    near: float = 0.01
    far: float = 1e3


@dataclass
class RenderOutput:
    """What ``rasterize()`` returns for one view."""

    color: Tensor  # [H, W, C]  background composited
    depth: Tensor  # [H, W]     expected depth sum_i w_i z_i
    depth_normalized: Tensor  # [H, W] depth / alpha (0 where alpha ~ 0)
    alpha: Tensor  # [H, W]     accumulated opacity sum_i w_i
    means2d: Tensor  # [N, 2]   projected means (px); retains grad for densification
    radii: Tensor  # [N]        int32 screen radius (0 = not visible)
    visible: Tensor  # [N]      bool, in front of the camera and touching the image
    normals: Tensor | None = None  # [H, W, 3] alpha-weighted camera-frame normals, normalised
    depths: Tensor | None = None  # [N] camera-frame z of each Gaussian


def empty_render(camera: RasterCamera, channels: int, background: Tensor | None, device: torch.device,
                 num_gaussians: int = 0) -> RenderOutput:
    """A background-only render (valid output for a model with no visible Gaussian)."""
    H, W = camera.height, camera.width
    bg = torch.zeros(channels, device=device) if background is None else background.to(device)
    color = bg.reshape(1, 1, -1).expand(H, W, channels).clone()
    zeros = torch.zeros(H, W, device=device)
    return RenderOutput(color=color, depth=zeros, depth_normalized=zeros.clone(), alpha=zeros.clone(),
                        means2d=torch.zeros(num_gaussians, 2, device=device),
                        radii=torch.zeros(num_gaussians, dtype=torch.int32, device=device),
                        visible=torch.zeros(num_gaussians, dtype=torch.bool, device=device))


@dataclass
class GramStats:
    """s-space Grams of one view (FisherRF, FISHERRF.md "Closed forms"; nbs_edge.fisher.gram): per Gaussian,
    over the pixels it reaches, with s = (mean2d x, y, conic a, b, c, opacity) and q = dalpha/ds."""

    rgb: Tensor  # [N, 6, 6]  sum_p u q q^T
    depth: Tensor  # [N, 7, 7] sum_p g g^T, g = (dD/dalpha q, w)
    w2: Tensor  # [N]         sum_p w^2
