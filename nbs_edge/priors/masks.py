"""Automatic masks: the interface and the factory (shared operations: mask_ops.py).

A generator returns masks ``[M, H, W]`` bool in alignment order: where masks overlap, the later
one wins. Generators here sort by decreasing area, so small detailed masks win over the large
regions that contain them.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from nbs_edge.config import MaskConfig
from nbs_edge.errors import ConfigError
from nbs_edge.priors.mask_ops import mask_iou, mask_nms, order_by_area
from nbs_edge.priors.views import PriorView


@runtime_checkable
class MaskGenerator(Protocol):
    """Automatic instance/segment masks for one view."""

    def generate(self, view: PriorView) -> np.ndarray:
        """Masks [M, H, W] bool at the view's size, in alignment order (later wins)."""
        ...


def make_mask_generator(cfg: MaskConfig, twin: MaskGenerator | None = None) -> MaskGenerator:
    """The configured generator: ``sam2`` (ONNX files), ``fallback`` (no model), ``sim`` (the twin's
    simulated masks), ``auto`` (the twin's when there is one, else fallback)."""
    if cfg.type == "sam2":
        from nbs_edge.priors.sam2_onnx import Sam2AutoMaskGenerator

        return Sam2AutoMaskGenerator(cfg)
    if cfg.type == "fallback" or (cfg.type == "auto" and twin is None):
        from nbs_edge.priors.masks_fallback import GraphSegmentMasks

        return GraphSegmentMasks(cfg)
    if twin is None:
        raise ConfigError("priors.masks.type = 'sim': only a twin rig simulates masks (camera.type 'sim', or a "
                          "replayed capture with /gt topics); use 'auto', 'fallback' or 'sam2'")
    return twin


__all__ = ["MaskGenerator", "make_mask_generator", "mask_iou", "mask_nms", "order_by_area"]
