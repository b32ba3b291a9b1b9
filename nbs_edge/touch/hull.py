"""Touch surface from the object masks' visual hull: right where the model's geometry is not (a mirror).

A specular object's sensor depth is the reflected path length, so its Gaussians sit at the reflection
(under the table); its silhouettes are still right. The hull:

- grid: cubic voxels of ``touch.hull_voxel_m`` within ``touch.hull_half_extent_m`` of the object centre,
  above the table plane;
- carving: a voxel centre that projects inside a view's image (in front of the camera) is *seen* by it and
  *carved* when the view's object mask is off there; a view that does not see a voxel does not carve it;
  the hull is the voxels seen by at least ``touch.hull_min_views`` views and carved by none. Depth-only
  (touch) views, and views without an object mask or with an empty one, take no part;
- surface: hull voxels with an empty 6-neighbour (below the table counts as full, so the hull's base on the
  table is not surface); the outward normal is minus the gradient of the occupancy smoothed by a
  Gaussian of ``NORMAL_SIGMA_VOXELS`` (on a sphere: within 6 deg of radial at 2 mm voxels, 19 deg at sigma 1).

``surface_source`` (resolved once per touch phase, on the vision-phase model) and ``touch_surface`` are the one
place the touch stage and ``bench.touch`` get their candidate surface from (``touch.surface_source``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from nbs_edge.config import TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import SurfacePoints, object_surface

NO_GAUSSIAN = -1  # SurfacePoints.index of a hull point (it is not drawn from a Gaussian)
NORMAL_SIGMA_VOXELS = 2.0  # occupancy smoothing for the normals


@dataclass(frozen=True, eq=False)
class HullGrid:
    """A carved voxel grid."""

    origin: np.ndarray  # [3] centre of voxel (0, 0, 0), base frame
    voxel_m: float
    occupied: np.ndarray  # [X, Y, Z] bool: in the hull
    seen: np.ndarray  # [X, Y, Z] int: views that see the voxel

    def centres(self, ijk: np.ndarray) -> np.ndarray:
        """[M, 3] base-frame centres of voxels ``ijk`` [M, 3]."""
        return self.origin + self.voxel_m * np.asarray(ijk, dtype=np.float64)


def mask_views(views: Sequence[TrainingView]) -> list[TrainingView]:
    """The views that carve: with an image and a non-empty object mask (no depth-only touch views; a view
    whose mask lost the object says nothing about where it is)."""
    return [v for v in views if v.image is not None and v.object_mask is not None and bool(v.object_mask.any())]


def carve(views: Sequence[TrainingView], centre: np.ndarray, half_extent_m: float, voxel_m: float,
          table_z: float, min_views: int = 2) -> HullGrid:
    """The visual hull of the views' object masks in the box around ``centre`` above ``table_z`` (module
    docstring). DataError when no view has an image and an object mask, or the box is empty."""
    carvers = mask_views(views)
    if not carvers:
        raise DataError(f"visual hull: none of the {len(views)} views has an image and a non-empty object mask")
    c = np.asarray(centre, dtype=np.float64).reshape(3)
    lo = c - half_extent_m
    lo[2] = max(lo[2], table_z + 0.5 * voxel_m)
    hi = c + half_extent_m
    n = np.floor((hi - lo) / voxel_m).astype(int) + 1
    if np.any(n <= 0) or voxel_m <= 0:
        raise DataError(f"visual hull: empty grid (centre {c.tolist()}, half extent {half_extent_m} m, "
                        f"table z {table_z} m, voxel {voxel_m} m)")
    axes = [lo[k] + voxel_m * np.arange(n[k]) for k in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    seen = np.zeros(len(pts), dtype=np.int32)
    carved = np.zeros(len(pts), dtype=bool)
    for v in carvers:
        T = inverse(v.T_world_camera)
        cam_pts = pts @ T[:3, :3].T + T[:3, 3]
        uv, front = v.camera.project(cam_pts)
        col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        inside = front & (col >= 0) & (col < v.camera.width) & (row >= 0) & (row < v.camera.height)
        mask = v.object_mask.numpy() > 0.5
        on = np.zeros(len(pts), dtype=bool)
        on[inside] = mask[row[inside], col[inside]]
        seen += inside
        carved |= inside & ~on
    occupied = (seen >= min_views) & ~carved
    return HullGrid(lo, voxel_m, occupied.reshape(n), seen.reshape(n))


def hull_surface(grid: HullGrid, centre: np.ndarray | None = None) -> SurfacePoints:
    """The hull's surface voxels and outward normals (module docstring); empty when the hull is."""
    occ = grid.occupied
    pad = 3
    # outside the box is empty, below the table (the grid's z = 0 side) is full: the base is not surface
    full = np.pad(occ, pad, mode="constant", constant_values=False)
    full[pad:-pad, pad:-pad, :pad] = occ[:, :, :1]
    inner = full[pad:-pad, pad:-pad, pad:-pad]
    shifted = [np.roll(full, s, axis=a)[pad:-pad, pad:-pad, pad:-pad] for a in range(3) for s in (1, -1)]
    surface = inner & ~np.logical_and.reduce(shifted)
    smooth = ndimage.gaussian_filter(full.astype(np.float64), sigma=NORMAL_SIGMA_VOXELS)
    grad = np.stack(np.gradient(smooth), axis=-1)[pad:-pad, pad:-pad, pad:-pad]
    ijk = np.argwhere(surface)
    g = -grad[surface]
    norm = np.linalg.norm(g, axis=1)
    ok = norm > 1e-9
    ijk, g, norm = ijk[ok], g[ok], norm[ok]
    points = grid.centres(ijk)
    if centre is not None:
        c = np.asarray(centre, dtype=np.float64).reshape(3)
    else:
        c = points.mean(axis=0) if len(points) else np.zeros(3)
    return SurfacePoints(np.full(len(points), NO_GAUSSIAN, dtype=np.int64), points, g / norm[:, None], c)


def visual_hull_surface(views: Sequence[TrainingView], touch: TouchConfig, centre: np.ndarray,
                        table_z: float) -> SurfacePoints:
    """``hull_surface(carve(...))`` with the ``touch.hull_*`` settings around ``centre``."""
    grid = carve(views, centre, touch.hull_half_extent_m, touch.hull_voxel_m, table_z, touch.hull_min_views)
    return hull_surface(grid, centre)


def model_surface_usable(surface: SurfacePoints, touch: TouchConfig, table_z: float) -> bool:
    """The model's surface is usable for touches: at least ``touch.candidates`` points, at most half of them
    below the table."""
    n = len(surface.points)
    return n >= touch.candidates and int((surface.points[:, 2] < table_z).sum()) * 2 <= n


def surface_source(model: Gaussians, views: Sequence[TrainingView], touch: TouchConfig, table_z: float) -> str:
    """``touch.surface_source``, with "auto" resolved on ``model``: "model" when ``model_surface_usable`` or
    no view has a mask, else "hull". Callers resolve it once, on the vision-phase model, and keep it for
    the touch phase: the contact Gaussians of a first touch would otherwise make a mirror's model look
    usable and pull every later candidate onto that one patch."""
    if touch.surface_source != "auto":
        return touch.surface_source
    if model_surface_usable(object_surface(model, touch.min_opacity), touch, table_z) or not mask_views(views):
        return "model"
    return "hull"


def touch_surface(model: Gaussians, views: Sequence[TrainingView], touch: TouchConfig, centre: np.ndarray,
                  table_z: float, source: str) -> SurfacePoints:
    """The candidate surface from ``source`` (``surface_source``): "model", the object's Gaussians
    (``object_surface``), or "hull", the views' visual hull (DataError without mask views)."""
    if source == "hull":
        return visual_hull_surface(views, touch, centre, table_z)
    if source != "model":
        raise DataError(f"touch surface: unknown source {source!r} (model or hull)")
    return object_surface(model, touch.min_opacity)
