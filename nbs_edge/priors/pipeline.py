"""Per-view priors, as the supervisor uses them: view in, everything the trainer needs out.

rgb + sensor depth + pose -> monocular depth -> automatic masks -> object mask (prompted on the
first view, propagated afterwards) -> global and per-mask alignment -> normals, with a report and
stage timings. ``lift`` turns the initial views' aligned depth into initial Gaussians.

Backends come from config (``onnx`` / ``sam2`` / ``fallback``) or, for ``sim`` (and ``auto`` on a
twin rig), are the twin's simulated models: objects with the MonoDepth / MaskGenerator /
ObjectMasker methods that a rig's ground truth provides.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from nbs_edge.config import PriorsConfig
from nbs_edge.priors.alignment import AffineFit, AlignmentReport, AlignmentResult, align_depth
from nbs_edge.priors.lifting import LiftedGaussians, lift_views
from nbs_edge.priors.masks import MaskGenerator, make_mask_generator
from nbs_edge.priors.mono_depth import MonoDepth, make_mono_depth
from nbs_edge.priors.normals import normals_from_depth
from nbs_edge.priors.object_mask import ObjectMaskTracker
from nbs_edge.priors.views import PriorView


@runtime_checkable
class ObjectMasker(Protocol):
    """Object mask per view from one point prompt on the first view."""

    def start(self, view: PriorView, point_uv: tuple[float, float]) -> np.ndarray:
        """Object mask [H, W] bool of the first view."""
        ...

    def track(self, view: PriorView) -> np.ndarray:
        """Object mask [H, W] bool of a later view."""
        ...


@dataclass(frozen=True, eq=False)
class ViewPriors:
    """Priors of one view.

    mono: [H, W] float32 raw monocular output (kind ``mono_kind``)
    masks: [M, H, W] bool automatic masks in alignment order
    object_mask: [H, W] bool or None (no object prompt given yet)
    alignment: depth_global (Pearson target), depth (per-mask aligned), labels, fits, report
    normals: [H, W, 3] float32 camera-frame normals of the aligned depth; normals_valid [H, W] bool
    timings_s: seconds per stage
    """

    view_id: int | str
    mono: np.ndarray
    mono_kind: str
    masks: np.ndarray
    object_mask: np.ndarray | None
    alignment: AlignmentResult
    normals: np.ndarray
    normals_valid: np.ndarray
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def depth(self) -> np.ndarray:
        """Per-mask aligned depth [H, W] float32 (lifting, normals, depth MSE target)."""
        return self.alignment.depth

    @property
    def depth_global(self) -> np.ndarray:
        """Globally aligned depth [H, W] float32 (Pearson target)."""
        return self.alignment.depth_global

    @property
    def confidence(self) -> np.ndarray:
        """[H, W] bool: the sensor corroborates the aligned depth there (the hybrid loss's metric weight)."""
        c = self.alignment.confidence
        return np.zeros(self.alignment.depth.shape, bool) if c is None else c

    @property
    def report(self) -> AlignmentReport:
        return self.alignment.report

    def summary(self) -> dict:
        """JSON-friendly record of what was done (for the session recording and logs)."""
        return {"view_id": self.view_id, "mono_kind": self.mono_kind, "masks": int(self.masks.shape[0]),
                "object_pixels": int(self.object_mask.sum()) if self.object_mask is not None else None,
                "alignment": self.report.to_dict(), "timings_s": dict(self.timings_s)}


class PriorPipeline:
    """Computes ViewPriors view after view; remembers the object track and the last global fit."""

    def __init__(
        self,
        cfg: PriorsConfig,
        mono: MonoDepth,
        masks: MaskGenerator | None = None,
        object_masker: ObjectMasker | None = None,
        sensor_noise: tuple[float, float] = (0.002, 0.004),
    ) -> None:
        self.cfg = cfg
        self.sensor_noise = sensor_noise  # the camera's depth noise (base m, quadratic 1/m): camera.depth_noise_*
        self.mono = mono
        self.masks = masks
        self.object_masker = object_masker
        self._object_started = False
        self._last_global: AffineFit | None = None

    @classmethod
    def from_config(
        cls,
        cfg: PriorsConfig,
        twin_mono: MonoDepth | None = None,
        twin_masks: MaskGenerator | None = None,
        twin_object: ObjectMasker | None = None,
        sensor_noise: tuple[float, float] = (0.002, 0.004),
    ) -> PriorPipeline:
        """Backends from ``cfg``; ``sim`` (and ``auto``, when given) take the twin's models. Models are
        opened (and checked) here, so a bad model file fails at start-up."""
        mono = make_mono_depth(cfg.mono_depth, twin_mono)
        masks = make_mask_generator(cfg.masks, twin_masks)
        if twin_object is not None and masks is twin_masks:
            obj: ObjectMasker = twin_object
        else:
            sam = getattr(masks, "model", None) if cfg.masks.type == "sam2" else None
            obj = ObjectMaskTracker(cfg.masks, sam=sam)
        return cls(cfg, mono, masks, obj, sensor_noise)

    def process(self, view: PriorView, object_prompt: tuple[float, float] | None = None) -> ViewPriors:
        """All priors of ``view``. ``object_prompt`` (u, v) starts the object track (first view)."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        mono = np.asarray(self.mono.predict(view), dtype=np.float32)
        timings["mono_depth"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        masks = self.masks.generate(view) if self.masks is not None else np.zeros((0, *view.shape), bool)
        timings["masks"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        object_mask = None
        if self.object_masker is not None:
            if object_prompt is not None:
                object_mask = self.object_masker.start(view, object_prompt)
                self._object_started = True
            elif self._object_started:
                object_mask = self.object_masker.track(view)
        timings["object_mask"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        aligned = align_depth(mono, view.depth, masks, kind=self.mono.output_kind, object_mask=object_mask,
                              cfg=self.cfg.alignment, previous_global=self._last_global, view_id=view.view_id,
                              sensor_noise=self.sensor_noise)
        if aligned.report.global_source == "fitted":
            self._last_global = aligned.report.global_fit
        timings["alignment"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        normals, normals_valid = normals_from_depth(aligned.depth, view.camera)
        timings["normals"] = time.perf_counter() - t0
        return ViewPriors(view.view_id, mono, self.mono.output_kind, masks, object_mask, aligned, normals,
                          normals_valid, timings)

    def lift(self, views: Sequence[PriorView], priors: Sequence[ViewPriors], seed: int = 0) -> LiftedGaussians:
        """Initial Gaussians from the aligned depth of ``views`` (with their ``priors``)."""
        return lift_views(views, [p.depth for p in priors], self.cfg.lifting,
                          [p.object_mask for p in priors], seed=seed)
