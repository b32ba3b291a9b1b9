"""The image losses of a training step in one native pass (csrc/losses.c): L1, SSIM, the depth loss, depth TV, the
normal loss and the object-mask BCE, values and gradients together; ``losses.py`` holds the torch reference of
each term (same values, <= 1e-5).

``image_losses`` returns unweighted terms (``ssim`` is the SSIM itself; the D-SSIM term is ``1 - ssim``) as
scalars differentiable w.r.t. the rendered RGB, depth, normals and mask logit. ``available`` says whether the
fused pass applies (compiled kernel, CPU tensors, images at least 11 x 11).
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat import kernel
from nbs_edge.splat.losses import SSIM_WINDOW

DEPTH_MODES = {"none": 0, "pearson": 1, "mse": 2, "l1": 3}
TERMS = ("l1", "ssim", "depth", "depth_tv", "normal", "mask_bce")


def available(rgb: Tensor) -> bool:
    return (kernel.available() and rgb.device.type == "cpu" and rgb.dim() == 3 and rgb.shape[0] >= SSIM_WINDOW
            and rgb.shape[1] >= SSIM_WINDOW)


def _f32(t: Tensor | None) -> Tensor | None:
    return None if t is None else t.detach().to(torch.float32).contiguous()


def _mask(m: Tensor | None) -> Tensor | None:
    return None if m is None else m.detach().to(torch.uint8).contiguous()


def _ptr(t: Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


class _ImageLosses(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rgb: Tensor, depth: Tensor | None, normals: Tensor | None, logit: Tensor | None,
                targets: tuple, mode: int) -> Tensor:
        target, valid, depth_target, depth_mask, normal_target, normal_mask, mask_target = targets
        H, W, C = rgb.shape
        keep = [_f32(rgb), _f32(target), _mask(valid), _f32(depth), _f32(depth_target), _mask(depth_mask),
                _f32(normals), _f32(normal_target), _mask(normal_mask), _f32(logit), _f32(mask_target)]
        terms = torch.empty(len(TERMS))
        grads = [torch.empty(H, W, C), torch.empty(H, W, C)]
        grads += [torch.empty(H, W), torch.empty(H, W)] if depth is not None else [None, None]
        grads += [torch.empty(H, W, 3) if normals is not None else None]
        grads += [torch.empty(H, W) if logit is not None else None]
        rc = kernel.library().nbs_image_losses(H, W, C, *map(_ptr, keep[:5]), mode, *map(_ptr, keep[5:]),
                                               terms.data_ptr(), *map(_ptr, grads), kernel.kernel_threads())
        if rc != 0:
            raise DataError(f"image losses: failed (code {rc}) for a {H}x{W} image")
        ctx.grads = grads
        ctx.dtypes = tuple(None if t is None else t.dtype for t in (rgb, depth, normals, logit))
        return terms.to(rgb.dtype)

    @staticmethod
    def backward(ctx, g: Tensor):
        g = g.float()
        g_l1, g_ssim, g_depth, g_tv, g_normal, g_bce = ctx.grads
        dt_rgb, dt_depth, dt_normals, dt_logit = ctx.dtypes
        out_rgb = (g[0] * g_l1 + g[1] * g_ssim).to(dt_rgb)
        out_depth = None if g_depth is None else (g[2] * g_depth + g[3] * g_tv).to(dt_depth)
        out_normals = None if g_normal is None else (g[4] * g_normal).to(dt_normals)
        out_logit = None if g_bce is None else (g[5] * g_bce).to(dt_logit)
        return out_rgb, out_depth, out_normals, out_logit, None, None


def image_losses(rgb: Tensor, target: Tensor, valid: Tensor | None = None, depth: Tensor | None = None,
                 depth_target: Tensor | None = None, depth_mode: str = "none", depth_mask: Tensor | None = None,
                 normals: Tensor | None = None, normal_target: Tensor | None = None,
                 normal_mask: Tensor | None = None, mask_logit: Tensor | None = None,
                 mask_target: Tensor | None = None) -> dict[str, Tensor]:
    """rgb, target [H, W, C] (colour), valid [H, W] bool (the L1 and BCE mask; SSIM uses every window), depth [H, W]
    (TV always; the depth loss against depth_target [H, W] with ``depth_mode`` over finite, positive target
    pixels inside depth_mask [H, W]), normals / normal_target [H, W, 3] over normal_mask [H, W], mask_logit /
    mask_target [H, W] -> {"l1", "ssim", "depth", "depth_tv", "normal", "mask_bce"} (0 for absent inputs)."""
    if depth_mode not in DEPTH_MODES:
        raise DataError(f"image_losses: depth_mode must be one of {tuple(DEPTH_MODES)}, got {depth_mode!r}")
    if tuple(target.shape) != tuple(rgb.shape):
        raise DataError(f"image_losses: target {tuple(target.shape)} and prediction {tuple(rgb.shape)} differ")
    hw = tuple(rgb.shape[:2])
    for name, t, shape in (("valid", valid, hw), ("depth", depth, hw), ("depth_target", depth_target, hw),
                           ("depth_mask", depth_mask, hw), ("normals", normals, hw + (3,)),
                           ("normal_target", normal_target, hw + (3,)), ("normal_mask", normal_mask, hw),
                           ("mask_logit", mask_logit, hw), ("mask_target", mask_target, hw)):
        if t is not None and tuple(t.shape) != shape:
            raise DataError(f"image_losses: {name} must be {list(shape)}, got {tuple(t.shape)}")
    if (normals is None) != (normal_target is None) or (mask_logit is None) != (mask_target is None):
        raise DataError("image_losses: normals and mask_logit each need their target")
    mode = DEPTH_MODES[depth_mode] if depth_target is not None and depth is not None else 0
    targets = (target, valid, depth_target, depth_mask, normal_target, normal_mask, mask_target)
    terms = _ImageLosses.apply(rgb, depth, normals, mask_logit, targets, mode)
    return dict(zip(TERMS, terms.unbind(), strict=True))
