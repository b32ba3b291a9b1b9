"""CUDA backend: ``gsplat.rasterization`` (the ``[gpu]`` extra) adapted to ``RenderOutput``.

Same conventions as the CPU backends (gsplat's own); the only known difference is gsplat's alpha cap
(0.999 in its kernels vs 0.99 here), which matters only for nearly opaque Gaussian centres.
Normals are rendered as three extra colour channels, expected depth with ``render_mode="RGB+D"``.
"""

from __future__ import annotations

import importlib.util
from functools import cache

import torch
from torch import Tensor

from nbs_edge.splat.project import camera_normals, quat_to_rotmat
from nbs_edge.splat.types import RasterCamera, RenderOutput

ALPHA_EPS = 1e-6


@cache
def gsplat_installed() -> bool:
    return importlib.util.find_spec("gsplat") is not None


def gsplat_available() -> bool:
    """gsplat importable and a CUDA device present."""
    return gsplat_installed() and torch.cuda.is_available()


def gaussian_camera_normals(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor) -> Tensor:
    """[N, 3] camera-frame normals with the CPU backends' rule (project.camera_normals)."""
    R, t = viewmat[:3, :3].to(means.dtype), viewmat[:3, 3].to(means.dtype)
    return camera_normals(R @ quat_to_rotmat(quats), means @ R.T + t, scales)


def rasterize_gsplat(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                     camera: RasterCamera, background: Tensor | None, render_normals: bool) -> RenderOutput:
    """Render with gsplat on the tensors' CUDA device (inputs already validated by rasterize())."""
    from gsplat import rasterization

    C = colors.shape[1]
    feats = colors
    bg = background
    if render_normals:
        feats = torch.cat((colors, gaussian_camera_normals(means, quats, scales, camera.viewmat)), dim=1)
        if bg is not None:
            bg = torch.cat((bg, bg.new_zeros(3)))
    viewmat = camera.viewmat.to(means)
    K = camera.K.to(means)
    render, alphas, meta = rasterization(
        means, quats, scales, opacities, feats, viewmats=viewmat[None], Ks=K[None],
        width=camera.width, height=camera.height, near_plane=camera.near, far_plane=camera.far,
        eps2d=0.3, packed=False, backgrounds=None if bg is None else bg[None].to(means),
        render_mode="RGB+D", rasterize_mode="classic")
    render, alpha = render[0], alphas[0, ..., 0]  # [H, W, D+1], [H, W]
    depth = render[..., -1]
    depth_normalized = torch.where(alpha > ALPHA_EPS, depth / alpha.clamp(min=ALPHA_EPS), torch.zeros_like(depth))
    normals = None
    if render_normals:
        n = render[..., C:C + 3]
        norm = n.norm(dim=-1, keepdim=True)
        normals = torch.where(norm > 1e-8, n / norm.clamp(min=1e-8), torch.zeros_like(n))
    radii = meta["radii"][0]
    if radii.dim() == 2:  # gsplat >= 1.5 returns per-axis radii [N, 2]
        radii = radii.max(dim=-1).values
    radii = radii.to(torch.int32)
    return RenderOutput(color=render[..., :C], depth=depth, depth_normalized=depth_normalized, alpha=alpha,
                        means2d=_means2d_with_grad(meta["means2d"]), radii=radii, visible=radii > 0,
                        normals=normals, depths=meta["depths"][0])


def _means2d_with_grad(means2d: Tensor) -> Tensor:
    """[1, N, 2] gsplat means2d -> [N, 2] tensor whose ``.grad`` is filled on backward (densification).

    The returned tensor is a leaf copy; a hook on gsplat's tensor writes its gradient there, so callers
    read ``out.means2d.grad`` exactly as with the CPU backends.
    """
    holder = means2d[0].detach().requires_grad_(means2d.requires_grad)
    if means2d.requires_grad:
        def _store(grad: Tensor) -> None:
            holder.grad = grad[0].clone() if holder.grad is None else holder.grad + grad[0]

        means2d.register_hook(_store)
    return holder
