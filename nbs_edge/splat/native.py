"""The C library's projection, SH and binning entry points (csrc/project.c, sh.c, binning.c) for torch tensors.

``project_native`` and ``sh_colors_native`` are ``torch.autograd.Function``s (float32 maths, results in the
inputs' dtype); their torch references are ``project.project_gaussians`` and ``sh.view_colors_torch``.
``bin_native`` returns the same ``TileBins`` as ``binning.bin_gaussians`` plus the per-Gaussian row lists
the backward reduces over. The per-tile cap: a tile with more intersections than ``max_per_tile`` raises
``RasterCapacityError`` (nothing is truncated).
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.binning import TileBins, tile_grid
from nbs_edge.splat.kernel import kernel_threads, library
from nbs_edge.splat.project import EPS2D, Projection
from nbs_edge.splat.types import RasterCamera

MAX_PER_TILE = 1 << 16  # intersections per 16x16 tile (memory stays linear in Gaussians + pixels)
MAX_INTERSECTIONS = (1 << 31) - 1  # int32 row indices


class RasterCapacityError(DataError):
    """More (tile, Gaussian) intersections than the per-tile cap: the render is refused, never truncated."""


def _f32(t: Tensor) -> Tensor:
    return t.detach().to(torch.float32).contiguous()


def _view_args(camera: RasterCamera) -> list:
    K = camera.K.detach().double()
    intr = torch.tensor([float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])], dtype=torch.float32)
    return [_f32(camera.viewmat), intr, camera.width, camera.height, float(camera.near), float(camera.far), EPS2D]


def _ptrs(args: list) -> list:
    """Pointers of the tensors in ``args`` (other entries as they are); the caller keeps ``args`` alive."""
    return [a.data_ptr() if isinstance(a, Tensor) else a for a in args]


class _ProjectFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, opacities: Tensor,
                camera: RasterCamera, normals: bool):
        N = means.shape[0]
        inputs = [_f32(means), _f32(quats), _f32(scales)]
        view = _view_args(camera)
        m2, con, dep = torch.empty(N, 2), torch.empty(N, 3), torch.empty(N)
        radii, ext = torch.empty(N, dtype=torch.int32), torch.empty(N, 2)
        nrm = torch.empty(N, 3) if normals else None
        args = inputs + [_f32(opacities)] + view + [m2, con, dep, radii, ext]
        bad = library().nbs_project_forward(N, *_ptrs(args), nrm.data_ptr() if nrm is not None else None,
                                            kernel_threads())
        if bad >= 0:
            raise DataError(f"rasterize: Gaussian {bad} has a non-finite mean, quaternion or scale")
        ctx.save_for_backward(*inputs, radii)
        ctx.view, ctx.dtypes, ctx.normals = view, (means.dtype, quats.dtype, scales.dtype, viewmat.dtype), normals
        ctx.mark_non_differentiable(radii, ext)
        dt = means.dtype
        outs = (m2.to(dt), con.to(dt), dep.to(dt), (nrm if nrm is not None else torch.zeros(0, 3)).to(dt))
        return (*outs, radii, ext.to(dt))

    @staticmethod
    def backward(ctx, g_m2, g_con, g_dep, g_nrm, _g_radii, _g_ext):
        means, quats, scales, radii = ctx.saved_tensors
        N = means.shape[0]

        def grad(g: Tensor | None, *shape: int) -> Tensor:
            return torch.zeros(*shape) if g is None else _f32(g)

        gm, gq, gs, gv = torch.empty(N, 3), torch.empty(N, 4), torch.empty(N, 3), torch.empty(4, 4)
        nrm = grad(g_nrm, N, 3) if ctx.normals else None
        args = [means, quats, scales, radii] + ctx.view + [grad(g_m2, N, 2), grad(g_con, N, 3), grad(g_dep, N)]
        rc = library().nbs_project_backward(N, *_ptrs(args), nrm.data_ptr() if nrm is not None else None,
                                            *_ptrs([gm, gq, gs, gv]), kernel_threads())
        if rc != 0:
            raise MemoryError("projection backward: out of memory")
        dm, dq, ds, dv = ctx.dtypes
        return gm.to(dm), gq.to(dq), gs.to(ds), gv.to(dv), None, None, None


def project_native(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, camera: RasterCamera,
                   normals: bool = False) -> Projection:
    """``project.project_gaussians`` with the opacity-aware footprint, in C; differentiable w.r.t. means,
    quats, scales and ``camera.viewmat``. ``normals``: also the camera-frame normals [N, 3]."""
    m2, con, dep, nrm, radii, ext = _ProjectFunction.apply(means, quats, scales, camera.viewmat, opacities, camera,
                                                           normals)
    return Projection(means2d=m2, conics=con, depths=dep, radii=radii, extents=ext, normals=nrm if normals else None)


def bin_native(means2d: Tensor, radii: Tensor, depths: Tensor, extents: Tensor, width: int, height: int,
               max_per_tile: int = MAX_PER_TILE) -> TileBins:
    """Same bins as ``binning.bin_gaussians(..., extents=extents)``, plus the per-Gaussian row lists."""
    lib = library()
    tiles_x, tiles_y = tile_grid(width, height)
    N, T = means2d.shape[0], tiles_x * tiles_y
    m2, ext, rad, dep = _f32(means2d), _f32(extents), radii.to(torch.int32).contiguous(), _f32(depths)
    tile_counts, gauss_counts = torch.empty(T, dtype=torch.int32), torch.empty(N, dtype=torch.int32)
    M = int(lib.nbs_bin_count(N, *_ptrs([m2, ext, rad]), tiles_x, tiles_y, *_ptrs([tile_counts, gauss_counts])))
    if T and M:
        worst = int(tile_counts.max())
        if worst > max_per_tile or M > MAX_INTERSECTIONS:
            t = int(tile_counts.argmax())
            raise RasterCapacityError(
                f"rasterize: tile {t} (x {t % tiles_x}, y {t // tiles_x}) is covered by {worst} Gaussians, more "
                f"than the per-tile cap {max_per_tile} ({M} intersections in all); the render is refused rather "
                "than truncated: prune or shrink the Gaussians, or raise the cap")
    i32 = dict(dtype=torch.int32)
    tile_offsets, gauss_offsets = torch.empty(T + 1, **i32), torch.empty(N + 1, **i32)
    isect_gauss, isect_tile, gauss_rows = torch.empty(M, **i32), torch.empty(M, **i32), torch.empty(M, **i32)
    rc = lib.nbs_bin_fill(N, *_ptrs([m2, ext, rad, dep]), tiles_x, tiles_y,
                          *_ptrs([tile_counts, gauss_counts, tile_offsets, isect_gauss, isect_tile, gauss_offsets,
                                  gauss_rows]))
    if rc != 0:
        raise MemoryError("binning: out of memory")
    return TileBins(isect_gauss=isect_gauss, isect_tile=isect_tile, tile_offsets=tile_offsets, tiles_x=tiles_x,
                    tiles_y=tiles_y, width=width, height=height, gauss_offsets=gauss_offsets, gauss_rows=gauss_rows)


def hessian_diag_native(means: Tensor, quats: Tensor, scales: Tensor, proj: Projection, camera: RasterCamera,
                        gram: Tensor) -> tuple[Tensor, Tensor]:
    """FisherRF diag(J^T G J) [N, 11] for colour and depth from the Gram mode's reduced rows ``gram`` [N, GRAM_ROW]
    (kernel.gram_rows) and the projection Jacobian J = d(mean2d, conic, opacity, depth)/d(means, scales, quats,
    opacity), in C (csrc/project.c); Gaussians with ``proj.radii`` 0 get zeros. float32."""
    N = means.shape[0]
    args = [_f32(means), _f32(quats), _f32(scales), proj.radii.to(torch.int32).contiguous(), *_view_args(camera),
            gram.float().contiguous()]
    h_rgb, h_depth = torch.empty(N, 11), torch.empty(N, 11)
    library().nbs_hessian_diag(N, *_ptrs(args), gram.shape[1], h_rgb.data_ptr(), h_depth.data_ptr(), kernel_threads())
    return h_rgb, h_depth


class _ShFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means: Tensor, campos: Tensor, sh0: Tensor, shN: Tensor, degree: int):
        N, K = means.shape[0], shN.shape[1]
        inputs = [_f32(means), _f32(campos), _f32(sh0), _f32(shN)]
        colors = torch.empty(N, 3)
        library().nbs_sh_forward(N, degree, K, *_ptrs(inputs + [colors]), kernel_threads())
        ctx.save_for_backward(*inputs)
        ctx.degree, ctx.dtypes = degree, (means.dtype, campos.dtype, sh0.dtype, shN.dtype)
        return colors.to(sh0.dtype)

    @staticmethod
    def backward(ctx, g_colors):
        means, campos, sh0, shN = ctx.saved_tensors
        N, K = means.shape[0], shN.shape[1]
        g0, gn, gm, gc = torch.empty(N, 1, 3), torch.empty(N, K, 3), torch.empty(N, 3), torch.empty(3)
        args = [means, campos, sh0, shN, _f32(g_colors), g0, gn, gm, gc]
        rc = library().nbs_sh_backward(N, ctx.degree, K, *_ptrs(args), kernel_threads())
        if rc != 0:
            raise MemoryError("SH backward: out of memory")
        dm, dc, d0, dn = ctx.dtypes
        return gm.to(dm), gc.to(dc), g0.to(d0), gn.to(dn), None


def sh_color_jacobian_native(means: Tensor, colors: Tensor, campos: Tensor, degree: int) -> Tensor:
    """d colour / d SH coefficient [N, (degree + 1)^2, C] in C (csrc/sh.c): Y_k(dir) where the colour is not
    clamped; the values of ``fisher.sh_hessian.sh_color_jacobian`` (float32)."""
    N, C = colors.shape
    K = (degree + 1) ** 2
    args = [_f32(means), _f32(campos), _f32(colors)]
    jac = torch.empty(N, K, C)
    library().nbs_sh_color_jacobian(N, degree, C, *_ptrs(args), jac.data_ptr(), kernel_threads())
    return jac


def sh_colors_native(means: Tensor, campos: Tensor, sh0: Tensor, shN: Tensor, degree: int) -> Tensor:
    """RGB [N, 3] seen from ``campos`` [3]: means [N, 3], sh0 [N, 1, 3], shN [N, K, 3], 1 <= degree <= 3
    ((degree + 1)^2 - 1 <= K); same values as ``sh.view_colors_torch``."""
    return _ShFunction.apply(means, campos, sh0, shN, degree)
