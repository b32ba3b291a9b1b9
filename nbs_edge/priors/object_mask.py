"""The object mask in every view, from one point prompt on the first view.

First view: SAM2 segments the prompt point (the multimask output with the best predicted IoU);
without SAM2 the classical segment under the point seeds a GrabCut refinement. The mask's pixels
are back-projected with the (hole-filled) sensor depth and kept as world points, as is the
prompt's own 3D point. Every later view's mask adds its points (``accumulate``), so views far
from the first are seeded by the views between.

Every later view: those points are projected with the view's pose; the splatted projection,
closed and hole-filled, is the seed. With SAM2 the decoder is prompted with the reprojected prompt
point and the seed's innermost point, and the multimask output agreeing best with the seed wins.
Without SAM2 GrabCut refines the seed: certain foreground = the eroded seed, probable foreground
= the seed, certain background = far from the seed or with sensor depth outside the object's
projected depth range (+- ``object_depth_margin_m``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from nbs_edge.config import MaskConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse, transform_points
from nbs_edge.priors.masks_fallback import segment_labels
from nbs_edge.priors.mono_depth import fill_holes_nearest
from nbs_edge.priors.sam2_onnx import Sam2Onnx
from nbs_edge.priors.views import PriorView

MAX_POINTS = 20000


@dataclass
class ObjectTrack:
    """What the tracker remembers of the object: world points [N, 3] and the prompt point [3]."""

    points_world: np.ndarray
    prompt_world: np.ndarray
    notes: list[str] = field(default_factory=list)


class ObjectMaskTracker:
    """Object mask per view (see module doc); ``sam`` None selects the classical fallback."""

    def __init__(self, cfg: MaskConfig | None = None, sam: Sam2Onnx | None = None, seed: int = 0,
                 accumulate: bool = True) -> None:
        self.cfg = cfg or MaskConfig(type="fallback")
        self.sam = sam
        self.accumulate = accumulate
        self.track_state: ObjectTrack | None = None
        self._rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ first view

    def start(self, view: PriorView, point_uv: tuple[float, float]) -> np.ndarray:
        """Object mask [H, W] bool of the first view from the prompt pixel (u, v)."""
        H, W = view.shape
        u, v = float(point_uv[0]), float(point_uv[1])
        if not (0 <= u < W and 0 <= v < H):
            raise DataError(f"object mask (view {view.view_id}): prompt ({u}, {v}) outside the {W}x{H} image")
        if self.sam is not None:
            emb = self.sam.encode(view.rgb)
            logits, iou = self.sam.decode(emb, np.array([[[u, v]]]), np.ones((1, 1)))
            mask = self.sam.upsample(logits[0, int(np.argmax(iou[0]))], view.shape)
        else:
            labels = segment_labels(view.rgb, view.depth, self.cfg)
            seed = labels == labels[int(v), int(u)]
            mask = self._grabcut(view.rgb, seed, np.ones_like(seed))
            if not mask[int(v), int(u)]:
                mask = seed
        depth = fill_holes_nearest(view.depth)
        pts = self._mask_points(view, mask, depth)
        prompt_cam = view.camera.unproject(np.array([u, v]), np.array(depth[int(v), int(u)]))
        self.track_state = ObjectTrack(pts, transform_points(view.T_world_camera, prompt_cam))
        if not len(pts):
            self.track_state.notes.append("first view: object mask has no depth; later views get empty masks")
        return mask

    def _mask_points(self, view: PriorView, mask: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """World points [n, 3] of the mask's pixels with depth, at most MAX_POINTS."""
        pts = transform_points(view.T_world_camera, view.camera.backproject_depth(depth)[mask & (depth > 0)])
        if len(pts) > MAX_POINTS:
            pts = pts[self._rng.choice(len(pts), MAX_POINTS, replace=False)]
        return pts

    def _remember(self, view: PriorView, mask: np.ndarray, allowed: np.ndarray) -> None:
        """Add a later view's object points (sensor depth inside the depth gate) to the track."""
        assert self.track_state is not None
        new = self._mask_points(view, mask & allowed & (view.depth > 0), view.depth)
        pts = np.concatenate([self.track_state.points_world, new])
        if len(pts) > MAX_POINTS:
            pts = pts[self._rng.choice(len(pts), MAX_POINTS, replace=False)]
        self.track_state.points_world = pts

    # ------------------------------------------------------------------ later views

    def reproject(self, view: PriorView) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """Seed mask [H, W] bool, projected object depth [H, W] (0 where none) and depth range (m)."""
        if self.track_state is None:
            raise DataError("object mask: track() before start(): give the first view a point prompt")
        H, W = view.shape
        pts = transform_points(inverse(view.T_world_camera), self.track_state.points_world)
        uv, front = view.camera.project(pts)
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        seed = np.zeros((H, W), bool)
        zbuf = np.zeros((H, W), np.float32)
        if not inside.any():
            return seed, zbuf, (0.0, 0.0)
        iu, iv, z = uv[inside, 0].astype(int), uv[inside, 1].astype(int), pts[inside, 2]
        order = np.argsort(-z)  # nearest written last
        zbuf[iv[order], iu[order]] = z[order]
        seed[iv, iu] = True
        # close the gaps between splatted points: radius from the point density
        density = inside.sum() / max(1, np.count_nonzero(seed))
        r = int(np.clip(np.ceil(2.0 / np.sqrt(max(density, 1e-3))), 1, max(1, min(H, W) // 20)))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        seed = cv2.morphologyEx(seed.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool)
        seed = ndimage.binary_fill_holes(seed)
        return seed, zbuf, (float(z.min()), float(z.max()))

    def diameter(self) -> float:
        """Size of the remembered object points (m): twice the largest distance to their centroid."""
        pts = self.track_state.points_world if self.track_state is not None else np.zeros((0, 3))
        return 2.0 * float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).max()) if len(pts) else 0.0

    def track(self, view: PriorView) -> np.ndarray:
        """Object mask [H, W] bool of a later view (empty when the object is out of view)."""
        seed, _, (zmin, zmax) = self.reproject(view)
        if not seed.any():
            return seed
        # the visible surface may lie in front of every remembered point (they can be on the far
        # side): allow one object diameter in front, the margin behind
        m = self.cfg.object_depth_margin_m
        d = view.depth
        allowed = ~((d > 0) & ((d < zmin - self.diameter() - m) | (d > zmax + m)))
        mask = self._sam_refine(view, seed) if self.sam is not None else self._grabcut(view.rgb, seed, allowed)
        if self.accumulate:
            self._remember(view, mask, allowed)
        return mask

    def _sam_refine(self, view: PriorView, seed: np.ndarray) -> np.ndarray:
        assert self.track_state is not None
        H, W = view.shape
        pc = transform_points(inverse(view.T_world_camera), self.track_state.prompt_world)
        uv, front = view.camera.project(pc)
        inner = ndimage.distance_transform_edt(seed)
        iv, iu = np.unravel_index(int(np.argmax(inner)), seed.shape)
        points = [[iu + 0.5, iv + 0.5]]
        if front and 0 <= uv[0] < W and 0 <= uv[1] < H and seed[int(uv[1]), int(uv[0])]:
            points.insert(0, [float(uv[0]), float(uv[1])])
        emb = self.sam.encode(view.rgb)
        logits, _ = self.sam.decode(emb, np.array([points]), np.ones((1, len(points))))
        masks = self.sam.upsample(logits[0], view.shape)  # [c, H, W]
        inter = (masks & seed).sum(axis=(1, 2))
        union = (masks | seed).sum(axis=(1, 2))
        return masks[int(np.argmax(inter / np.maximum(union, 1)))]

    def _grabcut(self, rgb: np.ndarray, seed: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """GrabCut refinement of a seed mask; ``allowed`` False marks certain background."""
        if self.cfg.grabcut_iterations == 0 or not seed.any():
            return seed & allowed
        H, W = seed.shape
        ys, xs = np.nonzero(seed)
        size = max(int(np.ptp(ys)), int(np.ptp(xs)), 1)
        band = max(3, size)  # the object may extend one size beyond its reprojected part
        core_r = max(1, int(0.1 * size))
        s8 = seed.astype(np.uint8)
        near = cv2.dilate(s8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1,) * 2)).astype(bool)
        core = cv2.erode(s8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * core_r + 1,) * 2)).astype(bool)
        gc = np.full((H, W), cv2.GC_BGD, np.uint8)
        gc[near] = cv2.GC_PR_BGD
        gc[seed] = cv2.GC_PR_FGD
        gc[core] = cv2.GC_FGD
        gc[~allowed] = cv2.GC_BGD
        if not (gc == cv2.GC_BGD).any() and not (gc == cv2.GC_PR_BGD).any():
            return seed & allowed
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        try:
            cv2.grabCut(np.ascontiguousarray(rgb[..., ::-1]), gc, None, bgd, fgd, self.cfg.grabcut_iterations,
                        cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return seed & allowed
        mask = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        # keep the connected parts that touch the seed
        lab, n = ndimage.label(mask)
        if n > 1:
            hit = np.unique(lab[seed & mask])
            mask = np.isin(lab, hit[hit > 0])
        return mask if mask.any() else seed & allowed
