"""Initial Gaussians by lifting the aligned depth of the initial views (NBS_PIPELINE.md).

Per view: upsample by ``upsample`` (depth and object mask nearest, colour bilinear), keep a random
``fraction`` of the pixels that have depth, back-project them with the view's pose. Across views:
one point per ``dedup_voxel_m`` voxel (the first seen). Then one Gaussian per point: random or
sampled colour, a random rotation, opacity ``initial_opacity`` and an isotropic scale equal to the
mean distance to its ``knn`` nearest neighbours (scipy cKDTree).

The result is plain arrays; the splat model builds its ``Gaussians`` from them (log of the scales,
logit of the opacities are the model's business).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from nbs_edge.config import LiftingConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import transform_points
from nbs_edge.priors.views import PriorView, check_image_shape

MIN_SCALE_M = 1e-4
SINGLE_POINT_SCALE_M = 0.01


@dataclass(frozen=True, eq=False)
class LiftedGaussians:
    """Initial Gaussians, activated values.

    means: [N, 3] float32 world (m); colors: [N, 3] float32 RGB in [0, 1]; scales: [N, 3] float32 (m);
    quats: [N, 4] float32 unit (w, x, y, z); opacities: [N] float32 in (0, 1);
    is_object: [N] bool (lifted from the object mask); view_index: [N] int32 source view.
    """

    means: np.ndarray
    colors: np.ndarray
    scales: np.ndarray
    quats: np.ndarray
    opacities: np.ndarray
    is_object: np.ndarray
    view_index: np.ndarray

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def as_tensors(self, device: str = "cpu") -> dict:
        """The arrays as torch tensors (float32; is_object bool, view_index int64)."""
        import torch

        return {k: torch.as_tensor(getattr(self, k), device=device) for k in
                ("means", "colors", "scales", "quats", "opacities", "is_object", "view_index")}


def sample_view_points(
    view: PriorView,
    depth: np.ndarray,
    cfg: LiftingConfig,
    rng: np.random.Generator,
    object_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points [n, 3], their colours [n, 3] in [0, 1] and object flags [n] from one view."""
    check_image_shape("aligned depth", np.asarray(depth), view.shape, f"lifting (view {view.view_id}): ")
    u = cfg.upsample
    H, W = view.shape
    cam = view.camera.resized(W * u, H * u) if u > 1 else view.camera
    d = np.asarray(depth, np.float32)
    rgb = view.rgb
    obj = np.zeros(view.shape, bool) if object_mask is None else np.asarray(object_mask, bool)
    if object_mask is not None:
        check_image_shape("object mask", obj, view.shape, f"lifting (view {view.view_id}): ")
    if u > 1:
        d = cv2.resize(d, (W * u, H * u), interpolation=cv2.INTER_NEAREST)
        rgb = cv2.resize(rgb, (W * u, H * u), interpolation=cv2.INTER_LINEAR)
        obj = cv2.resize(obj.astype(np.uint8), (W * u, H * u), interpolation=cv2.INTER_NEAREST).astype(bool)
    idx = np.flatnonzero(d.ravel() > 0)
    k = min(idx.size, int(round(cfg.fraction * idx.size)))
    if k == 0 and idx.size:
        k = 1
    pick = rng.choice(idx, size=k, replace=False) if k else idx[:0]
    rows, cols = np.divmod(pick, W * u)
    uv = np.stack([cols + 0.5, rows + 0.5], axis=-1)
    pts = transform_points(view.T_world_camera, cam.unproject(uv, d[rows, cols]))
    return pts, rgb[rows, cols].astype(np.float32) / 255.0, obj[rows, cols]


def voxel_dedup(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of the first point in every occupied voxel of size ``voxel`` (all points when 0)."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def knn_scale(points: np.ndarray, k: int) -> np.ndarray:
    """Mean distance [N] of every point to its k nearest other points (cKDTree)."""
    n = len(points)
    if n == 0:
        return np.zeros(0)
    if n == 1:
        return np.full(1, SINGLE_POINT_SCALE_M)
    kk = min(k, n - 1)
    dist, _ = cKDTree(points).query(points, k=kk + 1)
    return np.maximum(dist[:, 1:].mean(axis=1), MIN_SCALE_M)


def random_quats(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random unit quaternions [n, 4] (w, x, y, z) with w >= 0."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def lift_views(
    views: Sequence[PriorView],
    depths: Sequence[np.ndarray],
    cfg: LiftingConfig | None = None,
    object_masks: Sequence[np.ndarray | None] | None = None,
    seed: int = 0,
) -> LiftedGaussians:
    """Initial Gaussians from the aligned depths [H, W] of ``views`` (see module doc)."""
    cfg = cfg or LiftingConfig()
    if len(views) != len(depths):
        raise DataError(f"lifting: {len(views)} views but {len(depths)} depth maps")
    masks = list(object_masks) if object_masks is not None else [None] * len(views)
    if len(masks) != len(views):
        raise DataError(f"lifting: {len(views)} views but {len(masks)} object masks")
    rng = np.random.default_rng(seed)
    parts = [sample_view_points(v, d, cfg, rng, m) for v, d, m in zip(views, depths, masks, strict=True)]
    pts = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3))
    cols = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 3), np.float32)
    obj = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, bool)
    view_index = np.concatenate([np.full(len(p[0]), i, np.int32) for i, p in enumerate(parts)]) if parts \
        else np.zeros(0, np.int32)
    keep = voxel_dedup(pts, cfg.dedup_voxel_m)
    pts, cols, obj, view_index = pts[keep], cols[keep], obj[keep], view_index[keep]
    n = len(pts)
    if cfg.colors == "random":
        cols = rng.uniform(0.0, 1.0, size=(n, 3))
    scale = knn_scale(pts, cfg.knn)
    return LiftedGaussians(
        means=pts.astype(np.float32),
        colors=np.asarray(cols, np.float32),
        scales=np.repeat(scale[:, None], 3, axis=1).astype(np.float32),
        quats=random_quats(n, rng).astype(np.float32),
        opacities=np.full(n, cfg.initial_opacity, np.float32),
        is_object=obj.astype(bool),
        view_index=view_index,
    )
