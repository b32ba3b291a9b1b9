"""Masks without a model: Felzenszwalb graph segmentation of colour, split at depth edges.

1. Felzenszwalb (scikit-image) on RGB in [0, 1]; ``min_size`` = ``min_area_px`` merges small
   segments into their neighbours.
2. Depth edges: pixels whose sensor depth differs from a 4-neighbour's by more than
   ``fallback_depth_jump`` x depth. Every colour segment is split into its connected parts
   without those pixels, so an object is separated from a same-coloured background behind it.
   Depth itself is not a feature: a slanted plane is one segment, not a stack of depth bands.
3. Edge pixels and parts smaller than ``min_area_px`` join their nearest remaining segment.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage

from nbs_edge.config import MaskConfig
from nbs_edge.errors import import_extra
from nbs_edge.priors.mask_ops import order_by_area
from nbs_edge.priors.views import PriorView


def _skimage() -> tuple[Any, Any]:
    """(felzenszwalb, label) of scikit-image (the ``[masks]`` extra), imported when first needed."""
    what = "model-free masks (priors.masks 'fallback')"
    measure = import_extra("skimage.measure", what, "scikit-image", "masks")
    segmentation = import_extra("skimage.segmentation", what, "scikit-image", "masks")
    return segmentation.felzenszwalb, measure.label


def depth_edges(depth: np.ndarray, rel_jump: float) -> np.ndarray:
    """Pixels [H, W] bool on a depth discontinuity (both sides of a jump > rel_jump x depth)."""
    d = np.asarray(depth, np.float64)
    edge = np.zeros(d.shape, bool)
    for a, b, sa, sb in ((d[:, :-1], d[:, 1:], np.s_[:, :-1], np.s_[:, 1:]),
                         (d[:-1, :], d[1:, :], np.s_[:-1, :], np.s_[1:, :])):
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > rel_jump * np.minimum(a, b))
        edge[sa] |= jump
        edge[sb] |= jump
    return edge


def _absorb(labels: np.ndarray, drop: np.ndarray) -> np.ndarray:
    """Give the pixels in ``drop`` the label of their nearest pixel outside it."""
    if not drop.any() or drop.all():
        return labels
    idx = ndimage.distance_transform_edt(drop, return_distances=False, return_indices=True)
    return labels[tuple(idx)]


def segment_labels(rgb: np.ndarray, depth: np.ndarray | None, cfg: MaskConfig) -> np.ndarray:
    """Segment label image [H, W] int (0..K-1) of colour [H, W, 3] uint8 and depth [H, W] metres."""
    felzenszwalb, connected_components = _skimage()
    min_size = max(cfg.min_area_px, 1)
    labels = felzenszwalb(rgb.astype(np.float64) / 255.0, scale=cfg.fallback_scale, sigma=cfg.fallback_sigma,
                          min_size=min_size, channel_axis=-1)
    if depth is not None and cfg.fallback_depth_jump > 0 and np.any(depth > 0):
        edges = depth_edges(depth, cfg.fallback_depth_jump)
        if edges.any():
            parts = connected_components(np.where(edges, -1, labels), background=-1, connectivity=1)
            labels = _absorb(parts, edges)
            ids, counts = np.unique(labels, return_counts=True)
            small = np.isin(labels, ids[counts < min_size])
            labels = _absorb(labels, small)
    _, labels = np.unique(labels, return_inverse=True)
    return labels.reshape(rgb.shape[:2])


def labels_to_masks(labels: np.ndarray) -> np.ndarray:
    """Label image [H, W] (non-negative ints) to masks [K, H, W] bool, one per label present."""
    ids = np.unique(labels)
    return labels[None] == ids[:, None, None]


class GraphSegmentMasks:
    """MaskGenerator without a model (see module doc)."""

    def __init__(self, cfg: MaskConfig | None = None) -> None:
        self.cfg = cfg or MaskConfig(type="fallback")
        _skimage()  # a missing extra is an error when the pipeline is built, before the first view

    @classmethod
    def from_config(cls, cfg: Any, context: dict | None = None) -> GraphSegmentMasks:
        return cls(cfg.priors.masks)

    def generate(self, view: PriorView) -> np.ndarray:
        labels = segment_labels(view.rgb, view.depth, self.cfg)
        return order_by_area(labels_to_masks(labels), self.cfg.min_area_px)
