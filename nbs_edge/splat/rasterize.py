"""Public entry point: ``rasterize()`` dispatches to the C kernel, the pure-torch reference or gsplat.

All backends share gsplat's conventions (see types.py / reference.py). Projection and tile binning are
``prepare.prepare``: in C for ``kernel``, in torch for ``reference`` (its oracle) and ``kernel-v1`` (round 1's
path: torch projection and binning with the 3-sigma footprint, then the C compositing, kept for the
benchmarks' ratio). Colour,
expected depth and normals are composited together as one feature matrix [N, C + 1 (+3)].
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from nbs_edge.errors import ConfigError, DataError, MissingExtraError
from nbs_edge.splat import kernel as kernel_backend
from nbs_edge.splat.prepare import prepare
from nbs_edge.splat.project import camera_normals
from nbs_edge.splat.reference import composite_reference
from nbs_edge.splat.types import RasterCamera, RenderOutput, empty_render

BACKENDS = ("auto", "kernel", "kernel-v1", "reference", "gsplat")
# backend -> prepare backend (projection + binning) and whether the C compositing runs
_PIPELINES = {"kernel": ("kernel", True), "kernel-v1": ("v1", True), "reference": ("torch", False)}
ALPHA_EPS = 1e-6  # depth_normalized = depth / alpha where alpha > ALPHA_EPS
_warned_missing_kernel = False
_warned_missing_gsplat = False


def rasterize(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
              camera: RasterCamera, background: Tensor | None = None, render_normals: bool = False,
              backend: str = "auto") -> RenderOutput:
    """Render one view.

    means [N,3], quats [N,4] (w,x,y,z, normalised inside), scales [N,3] activated (>0),
    opacities [N] activated in [0,1], colors [N,C] (C >= 1, already SH-evaluated), background [C] or
    None (zeros). Differentiable w.r.t. every Gaussian tensor and ``camera.viewmat``.
    """
    validate_inputs(means, quats, scales, opacities, colors, camera, background)
    chosen = resolve_backend(backend, means)
    if chosen == "gsplat":
        from nbs_edge.splat.gsplat_backend import rasterize_gsplat

        return rasterize_gsplat(means, quats, scales, opacities, colors, camera, background, render_normals)

    N, C = means.shape[0], colors.shape[1]
    if N == 0:
        return _background_only(camera, C, background, means, render_normals)
    prepare_backend, compiled = _PIPELINES[chosen]
    prep = prepare(means, quats, scales, opacities, camera, prepare_backend, normals=render_normals)
    proj, bins = prep.proj, prep.bins
    if bins.num_intersections == 0:
        out = _background_only(camera, C, background, means, render_normals)
        out.means2d, out.radii, out.visible, out.depths = proj.means2d, proj.radii, proj.visible, proj.depths
        return out

    parts = [colors.to(means.dtype), proj.depths[:, None]]
    if render_normals:
        parts.append(proj.normals if proj.normals is not None else camera_normals(proj.rot_cam, proj.means_cam,
                                                                                    scales))
    features = torch.cat(parts, dim=1)
    args = (proj.means2d, proj.conics, opacities.to(means.dtype), features, bins)
    if compiled:
        feat_img, alpha = kernel_backend.composite_kernel(*args, v1=chosen == "kernel-v1")
    else:
        feat_img, alpha = composite_reference(*args)

    color = feat_img[..., :C]
    if background is not None:
        color = color + (1.0 - alpha)[..., None] * background.to(color)
    depth = feat_img[..., C]
    depth_normalized = torch.where(alpha > ALPHA_EPS, depth / alpha.clamp(min=ALPHA_EPS), torch.zeros_like(depth))
    normals = None
    if render_normals:
        n = feat_img[..., C + 1:C + 4]
        norm = n.norm(dim=-1, keepdim=True)
        normals = torch.where(norm > 1e-8, n / norm.clamp(min=1e-8), torch.zeros_like(n))
    return RenderOutput(color=color, depth=depth, depth_normalized=depth_normalized, alpha=alpha,
                        means2d=proj.means2d, radii=proj.radii, visible=proj.visible, normals=normals,
                        depths=proj.depths)


def resolve_backend(backend: str, means: Tensor) -> str:
    """auto -> gsplat on a GPU (if importable), else the C kernel, else the reference (one warning)."""
    global _warned_missing_kernel, _warned_missing_gsplat
    if backend not in BACKENDS:
        raise DataError(f"rasterize: backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "gsplat" or (backend == "auto" and means.is_cuda):
        from nbs_edge.splat.gsplat_backend import gsplat_available

        if gsplat_available():
            return "gsplat"
        if backend == "gsplat":
            raise MissingExtraError("rasterize: backend 'gsplat'", "gsplat", "gpu")
    if backend == "reference":
        return "reference"
    if means.is_cuda:  # no gsplat: the pure-torch reference also runs on the GPU
        if not _warned_missing_gsplat:
            warnings.warn("nbs_edge.splat: gsplat not installed ([gpu] extra); rendering CUDA tensors with the "
                          "pure-torch reference rasterizer", RuntimeWarning, stacklevel=3)
            _warned_missing_gsplat = True
        return "reference"
    if kernel_backend.available():
        return "kernel-v1" if backend == "kernel-v1" else "kernel"
    if backend in ("kernel", "kernel-v1"):
        raise ConfigError(f"rasterize: backend '{backend}' requested but the compiled kernel is missing "
                        f"({kernel_backend.load_error()}); rebuild with `pip install -e .`")
    if not _warned_missing_kernel:
        warnings.warn(f"nbs_edge.splat: compiled CPU kernel not available ({kernel_backend.load_error()}); "
                      "falling back to the slow pure-torch reference rasterizer", RuntimeWarning, stacklevel=3)
        _warned_missing_kernel = True
    return "reference"


def _background_only(camera: RasterCamera, channels: int, background: Tensor | None, means: Tensor,
                     render_normals: bool) -> RenderOutput:
    out = empty_render(camera, channels, background, means.device, num_gaussians=means.shape[0])
    if render_normals:
        out.normals = torch.zeros(camera.height, camera.width, 3, device=means.device)
    out.depths = torch.zeros(means.shape[0], device=means.device)
    return out


def _check_finite(name: str, t: Tensor, per_gaussian: bool = False) -> None:
    """DataError if ``t`` is not floating point or holds NaN/inf; ``per_gaussian`` rows name the first bad index."""
    if not torch.is_floating_point(t):
        raise DataError(f"rasterize: {name} must be a floating-point tensor, got {t.dtype}")
    if t.numel() and not bool(torch.isfinite(t).all()):
        where = ""
        if per_gaussian:
            bad = ~torch.isfinite(t.reshape(t.shape[0], -1)).all(dim=1)
            where = f" (first at Gaussian {int(bad.nonzero()[0])})"
        raise DataError(f"rasterize: {name} contains NaN or inf{where}")


def validate_inputs(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                    camera: RasterCamera, background: Tensor | None) -> None:
    """Raise DataError naming the argument for wrong shapes, non-finite values or a bad camera."""
    if means.dim() != 2 or means.shape[1] != 3:
        raise DataError(f"rasterize: means must be [N, 3], got {tuple(means.shape)}")
    N = means.shape[0]
    expected = {"quats": (quats, (N, 4)), "scales": (scales, (N, 3)), "opacities": (opacities, (N,))}
    for name, (t, shape) in expected.items():
        if tuple(t.shape) != shape:
            raise DataError(f"rasterize: {name} must be {list(shape)} for N={N}, got {tuple(t.shape)}")
    if colors.dim() != 2 or colors.shape[0] != N or colors.shape[1] < 1:
        raise DataError(f"rasterize: colors must be [N={N}, C>=1], got {tuple(colors.shape)}")
    C = colors.shape[1]
    if background is not None and tuple(background.shape) != (C,):
        raise DataError(f"rasterize: background must be [{C}] (one value per colour channel), got "
                        f"{tuple(background.shape)}")
    if camera.width <= 0 or camera.height <= 0:
        raise DataError(f"rasterize: camera image size must be positive, got {camera.width}x{camera.height}")
    if tuple(camera.viewmat.shape) != (4, 4):
        raise DataError(f"rasterize: camera.viewmat must be [4, 4], got {tuple(camera.viewmat.shape)}")
    if tuple(camera.K.shape) != (3, 3):
        raise DataError(f"rasterize: camera.K must be [3, 3], got {tuple(camera.K.shape)}")
    _check_finite("camera.viewmat", camera.viewmat.detach())
    _check_finite("camera.K", camera.K.detach())
    if float(camera.K[0, 0]) <= 0 or float(camera.K[1, 1]) <= 0:
        raise DataError(f"rasterize: camera focal lengths must be positive, got fx={float(camera.K[0, 0])}, "
                        f"fy={float(camera.K[1, 1])}")
    if not 0 < camera.near < camera.far:
        raise DataError(f"rasterize: need 0 < camera.near < camera.far, got near={camera.near}, far={camera.far}")
    tensors = {"means": means, "quats": quats, "scales": scales, "opacities": opacities, "colors": colors}
    if background is not None:
        tensors["background"] = background
    for name, t in tensors.items():
        if t.device != means.device:
            raise DataError(f"rasterize: {name} is on {t.device} but means is on {means.device}")
        if not torch.is_floating_point(t):
            raise DataError(f"rasterize: {name} must be a floating-point tensor, got {t.dtype}")
    if kernel_backend.inputs_certainly_valid(means, quats, scales, opacities, colors, background):
        return  # one native pass instead of the torch checks below (they name the culprit when it says no)
    flat = torch.cat([t.detach().reshape(-1).to(means.dtype) for t in tensors.values()])
    if not bool(torch.isfinite(flat).all()):  # one pass over everything; name the culprit only on failure
        for name, t in tensors.items():
            _check_finite(name, t.detach(), per_gaussian=name != "background")
    if N:
        if bool((scales.detach() <= 0).any()):
            raise DataError("rasterize: scales must be activated (> 0); got a non-positive scale")
        if bool(((opacities.detach() < 0) | (opacities.detach() > 1)).any()):
            raise DataError("rasterize: opacities must be activated, in [0, 1]")
        if bool((quats.detach().norm(dim=-1) == 0).any()):
            raise DataError("rasterize: quats contains a zero quaternion")
