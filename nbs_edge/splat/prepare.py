"""One view's screen-space setup, shared by ``rasterize`` and the FisherRF Hessian: EWA projection and tile
binning of N Gaussians.

Backends: ``kernel`` (C: ``native.project_native`` + ``native.bin_native``, opacity-aware footprint, also the
camera normals when asked), ``torch`` (the reference: ``project.project_gaussians`` + ``binning.bin_gaussians``,
the same footprint, the input dtype), ``v1`` (torch with round 1's 3-sigma square footprint: backend
``kernel-v1``, kept for the benchmarks' ratio).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.binning import TileBins, bin_gaussians
from nbs_edge.splat.project import Projection, project_gaussians
from nbs_edge.splat.types import RasterCamera

PREPARE_BACKENDS = ("kernel", "torch", "v1")


@dataclass
class Prepared:
    """Projection of every Gaussian (N rows, culled ones with radius 0) and the intersections sorted per tile."""

    proj: Projection
    bins: TileBins


def prepare(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, camera: RasterCamera,
            backend: str = "torch", normals: bool = False) -> Prepared:
    """means [N,3], quats [N,4] (w,x,y,z, any norm), scales [N,3] and opacities [N] activated -> Prepared.

    The projection is differentiable w.r.t. the Gaussians and ``camera.viewmat``; ``proj.means2d`` retains
    its gradient when it has one (densification reads it). ``normals``: the kernel backend fills
    ``proj.normals`` (the torch ones give ``rot_cam`` / ``means_cam`` for ``project.camera_normals``)."""
    if backend not in PREPARE_BACKENDS:
        raise DataError(f"prepare: backend must be one of {PREPARE_BACKENDS}, got {backend!r}")
    if backend == "kernel":
        from nbs_edge.splat.native import bin_native, project_native

        proj = project_native(means, quats, scales, opacities, camera, normals)
    else:
        proj = project_gaussians(means, quats, scales, camera.viewmat, camera.K, camera.width, camera.height,
                                 camera.near, camera.far, opacities=opacities if backend == "torch" else None)
    if proj.means2d.requires_grad:
        proj.means2d.retain_grad()
    if backend == "kernel":
        bins = bin_native(proj.means2d, proj.radii, proj.depths, proj.extents, camera.width, camera.height)
    else:
        bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, camera.width, camera.height,
                             extents=proj.extents)
    return Prepared(proj, bins)
