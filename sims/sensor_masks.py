"""Automatic-mask simulator (SAM2-like) with realistic faults, and a point-prompt object mask.

From the view's instance ids (:class:`ViewTruth`; every surface is an instance: objects, table,
walls), ``generate`` returns one bool mask per instance of at least ``min_area_px`` pixels, with
faults at the rates of ``SimMaskConfig``:

- over-segmentation: each instance is split in two with probability ``over_segmentation_rate``
  (a cut through its centroid, perpendicular to its major axis);
- under-segmentation: each pair of touching (4-connected) unsplit instances is merged into one
  mask with probability ``under_segmentation_rate``; pairs are visited in random order and an
  instance is merged at most once (so with isolated pairs the rate is exact);
- spurious masks: Poisson(``spurious_per_view``) extra ellipses anywhere in the image;
- ragged edges: every boundary moves by a smooth random field of amplitude ``ragged_edge_px``.

Masks come sorted by area, largest first, like SAM's automatic generator. Draws are seeded by
``ViewTruth.seed`` so a view always gets the same masks.

Model ``"v2"`` (default; ``"v1"`` keeps the earlier behaviour) adds tracking failures of the propagated
object mask: in a view, with probability ``track_failure_rate``, the mask is lost (empty), leaks into
the neighbouring instance it touches most (the part of it within a third of the object's size), or
keeps only a part of the object (cut at a random line through it). ``track_failure(view)`` says which.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt, gaussian_filter

from nbs_edge.config import SimMaskConfig
from nbs_edge.errors import DataError
from nbs_edge.sims.view_truth import ViewTruth


def _signed_distance(mask: np.ndarray) -> np.ndarray:
    """Positive inside, negative outside (px)."""
    if not mask.any():
        return np.full(mask.shape, -1e3)
    if mask.all():
        return np.full(mask.shape, 1e3)
    return distance_transform_edt(mask) - distance_transform_edt(~mask)


def _split(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two halves of a mask, cut through the centroid perpendicular to the major axis."""
    ys, xs = np.nonzero(mask)
    pts = np.stack([xs, ys], 1).astype(np.float64)
    c = pts.mean(axis=0)
    cov = np.cov((pts - c).T) if len(pts) > 2 else np.eye(2)
    _, vecs = np.linalg.eigh(cov)
    major = vecs[:, -1]
    side = (pts - c) @ major > 0
    a = np.zeros_like(mask)
    b = np.zeros_like(mask)
    a[ys[side], xs[side]] = True
    b[ys[~side], xs[~side]] = True
    return a, b


class SimMaskGenerator:
    """``generate(rgb, view) -> list of bool masks [H, W]``; ``point_prompt`` / ``object_mask`` for the object."""

    def __init__(self, cfg: SimMaskConfig | None = None) -> None:
        self.cfg = cfg or SimMaskConfig()

    def _ragged(self, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        amp = self.cfg.ragged_edge_px
        if amp <= 0 or not mask.any():
            return mask.copy()
        field = gaussian_filter(rng.standard_normal(mask.shape), 2.0, mode="wrap")
        field *= amp / max(float(field.std()), 1e-12)
        return _signed_distance(mask) + field > 0

    def _adjacent_pairs(self, instances: np.ndarray, ids: list[int]) -> list[tuple[int, int]]:
        found = []
        for a, b in ((instances[:, :-1], instances[:, 1:]), (instances[:-1, :], instances[1:, :])):
            diff = a != b
            found.append(np.stack([a[diff], b[diff]], axis=1))
        pairs = np.sort(np.concatenate(found), axis=1)
        pairs = pairs[np.isin(pairs[:, 0], ids) & np.isin(pairs[:, 1], ids)]
        return [(int(x), int(y)) for x, y in np.unique(pairs, axis=0)] if len(pairs) else []

    def generate(self, rgb: np.ndarray | None, view: ViewTruth) -> list[np.ndarray]:
        """Automatic masks of the view (bool [H, W] each), largest first."""
        if rgb is not None and np.shape(rgb)[:2] != view.shape:
            raise DataError(f"SimMaskGenerator.generate: rgb shape {np.shape(rgb)} does not match the view {view.shape}")
        c = self.cfg
        rng = np.random.default_rng([view.seed, 0x3A5C])
        inst = view.instances
        ids, counts = np.unique(inst[inst > 0], return_counts=True)
        ids = [int(i) for i, n in zip(ids, counts, strict=True) if n >= c.min_area_px]
        split = {i for i in ids if rng.random() < c.over_segmentation_rate}
        groups: list[list[int]] = []
        used: set[int] = set(split)
        pairs = self._adjacent_pairs(inst, [i for i in ids if i not in split])
        for k in rng.permutation(len(pairs)):
            a, b = pairs[k]
            if rng.random() < c.under_segmentation_rate and a not in used and b not in used:
                groups.append([a, b])
                used |= {a, b}
        groups += [[i] for i in ids if i not in used]
        masks: list[np.ndarray] = []
        for g in groups:
            masks.append(np.isin(inst, g))
        for i in sorted(split):
            masks.extend(_split(inst == i))
        masks += [self._spurious(view.shape, rng) for _ in range(int(rng.poisson(c.spurious_per_view)))]
        masks = [self._ragged(m, rng) for m in masks]
        masks = [m for m in masks if m.any()]
        masks.sort(key=lambda m: -int(m.sum()))
        return masks

    def _spurious(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        h, w = shape
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(3, max(4, h / 8)), rng.uniform(3, max(4, w / 8))
        ang = rng.uniform(0, np.pi)
        yy, xx = np.mgrid[0:h, 0:w] + 0.5
        u = (xx - cx) * np.cos(ang) + (yy - cy) * np.sin(ang)
        v = -(xx - cx) * np.sin(ang) + (yy - cy) * np.cos(ang)
        m = (u / rx) ** 2 + (v / ry) ** 2 <= 1.0
        if not m.any():
            m[min(int(cy), h - 1), min(int(cx), w - 1)] = True
        return m

    def point_prompt(self, view: ViewTruth, uv: tuple[float, float]) -> np.ndarray:
        """Mask (bool [H, W]) of the instance under pixel ``uv`` (u right, v down), ragged; empty off-surface."""
        h, w = view.shape
        u, v = int(np.floor(uv[0])), int(np.floor(uv[1]))
        if not (0 <= u < w and 0 <= v < h):
            raise DataError(f"SimMaskGenerator.point_prompt: pixel {uv} is outside the {w}x{h} image")
        i = int(view.instances[v, u])
        if i == 0:
            return np.zeros((h, w), bool)
        return self._ragged(view.instances == i, np.random.default_rng([view.seed, 0x9A17]))

    def object_mask(self, view: ViewTruth) -> np.ndarray:
        """The target object's mask (bool [H, W]) as a propagated point prompt would give it: GT with ragged
        edges (v2: sometimes a tracking failure, ``track_failure``)."""
        m = self._ragged(view.object_mask, np.random.default_rng([view.seed, 0x0B1E]))
        m &= binary_dilation(view.object_mask, iterations=max(1, int(np.ceil(2 * self.cfg.ragged_edge_px))))
        mode = self.track_failure(view)
        if mode == "lost":
            return np.zeros_like(m)
        if mode == "leak":
            return m | self._leak(view)
        if mode == "partial":
            return m & self._part(view)
        return m

    def track_failure(self, view: ViewTruth) -> str | None:
        """None, or how the object mask fails in this view: 'lost', 'leak' or 'partial' (v2)."""
        if self.cfg.model != "v2" or not view.object_mask.any():
            return None
        rng = np.random.default_rng([view.seed, 0x7FA1])
        if rng.random() >= self.cfg.track_failure_rate:
            return None
        return ("lost", "leak", "partial")[int(rng.integers(3))]

    def _leak(self, view: ViewTruth) -> np.ndarray:
        """The part of the instance touching the object most that lies within a third of the object's size."""
        obj = view.object_mask
        ring = binary_dilation(obj, iterations=1) & ~obj
        ids, counts = np.unique(view.instances[ring & (view.instances > 0)], return_counts=True)
        if not len(ids):
            return np.zeros_like(obj)
        reach = max(2, int(round(np.sqrt(obj.sum()) / 3)))
        return (view.instances == ids[np.argmax(counts)]) & binary_dilation(obj, iterations=reach)

    def _part(self, view: ViewTruth) -> np.ndarray:
        """A random half-plane through the object's centroid (what is kept of a partly tracked mask)."""
        rng = np.random.default_rng([view.seed, 0x7FA2])
        ys, xs = np.nonzero(view.object_mask)
        ang = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:view.shape[0], 0:view.shape[1]]
        return (xx - xs.mean()) * np.cos(ang) + (yy - ys.mean()) * np.sin(ang) > 0
