"""One view's screen-space setup, shared by ``rasterize`` and the FisherRF Hessian: EWA projection and tile
binning of N Gaussians (``project.project_gaussians`` then ``binning.bin_gaussians``)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from nbs_edge.splat.binning import TileBins, bin_gaussians
from nbs_edge.splat.project import Projection, project_gaussians
from nbs_edge.splat.types import RasterCamera


@dataclass
class Prepared:
    """Projection of every Gaussian (N rows, culled ones with radius 0) and the intersections sorted per tile."""

    proj: Projection
    bins: TileBins


def prepare(means: Tensor, quats: Tensor, scales: Tensor, camera: RasterCamera) -> Prepared:
    """means [N,3], quats [N,4] (w,x,y,z, any norm), scales [N,3] activated -> Prepared.

    The projection is differentiable w.r.t. the Gaussians and ``camera.viewmat``; ``proj.means2d`` retains
    its gradient when it has one (densification reads it)."""
    proj = project_gaussians(means, quats, scales, camera.viewmat, camera.K, camera.width, camera.height,
                             camera.near, camera.far)
    if proj.means2d.requires_grad:
        proj.means2d.retain_grad()
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, camera.width, camera.height)
    return Prepared(proj, bins)
