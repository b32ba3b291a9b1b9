"""From a captured frame to a training view: priors, object prompt, TrainingView."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from nbs_edge.geometry import inverse
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.hal.truth import GroundTruth
from nbs_edge.priors.pipeline import PriorPipeline, ViewPriors
from nbs_edge.priors.views import PriorView
from nbs_edge.splat.types import RasterCamera
from nbs_edge.splat.views import TrainingView


def raster_camera(camera: Any, T_world_camera: np.ndarray) -> RasterCamera:
    """RasterCamera of a PinholeCamera at pose T_world_camera."""
    return RasterCamera(torch.as_tensor(inverse(T_world_camera), dtype=torch.float32),
                        torch.as_tensor(camera.K, dtype=torch.float32), camera.width, camera.height)


def prior_view(frame: RgbdFrame, index: int, use_depth: bool = True) -> PriorView:
    """The priors' input for a frame at its (checked) pose; its provenance lets a twin find the truth.
    ``use_depth=False`` (``camera.use_depth``): the frame's depth is left out (no reading anywhere)."""
    T = frame.T_base_camera if frame.T_base_camera is not None else np.eye(4)
    p = frame.provenance
    depth = frame.depth if use_depth else np.zeros(frame.depth.shape, np.float32)
    return PriorView(frame.color, depth, frame.intrinsics, T, index, seq=p.seq, t_device_ns=p.t_device_ns)


def training_view(frame: RgbdFrame, priors: ViewPriors, name: str) -> TrainingView:
    """TrainingView from a frame and its priors (per-mask aligned depth and its confidence, Pearson target,
    object mask)."""
    obj = priors.object_mask.astype(np.float32) if priors.object_mask is not None else None
    return TrainingView(frame.color.astype(np.float32) / 255.0, frame.intrinsics, frame.T_base_camera,
                        depth=priors.depth, mono_depth=priors.depth_global, object_mask=obj, name=name,
                        depth_confidence=priors.confidence.astype(np.float32))


def process_frame(pipeline: PriorPipeline, frame: RgbdFrame, index: int, truth: GroundTruth,
                  first: bool, use_depth: bool = True) -> tuple[PriorView, ViewPriors]:
    """Run every prior on one frame; the first view starts the object track from a point prompt
    (a twin's click on the object; on a real rig the image centre)."""
    pv = prior_view(frame, index, use_depth)
    prompt = None
    if first:
        prompt = truth.object_prompt(frame) if truth.available else (frame.intrinsics.cx, frame.intrinsics.cy)
    return pv, pipeline.process(pv, object_prompt=prompt)
