"""The per-view prior pipeline end to end: fallback backends, ONNX backends, a twin's prior models."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from priors_fixtures import ChannelMean, export, scene_camera, sphere_view

from nbs_edge.config import PriorsConfig
from nbs_edge.errors import ConfigError
from nbs_edge.priors import PriorPipeline, PriorView
from nbs_edge.priors.masks_fallback import GraphSegmentMasks
from nbs_edge.priors.mono_depth import FallbackMonoDepth
from nbs_edge.priors.onnx_model import ModelFileError

AZ = [0, 60, 120, 180, 240, 300]


def fallback_cfg(**kw) -> PriorsConfig:
    return PriorsConfig.model_validate({"mono_depth": {"type": "fallback"}, "masks": {"type": "fallback"}, **kw})


def capture(noise_m: float = 0.002, holes: float = 0.05):
    cam = scene_camera()
    rng = np.random.default_rng(0)
    out = []
    for i, az in enumerate(AZ):
        v, r = sphere_view(cam, az, view_id=i)
        d = v.depth + rng.normal(0, noise_m, v.depth.shape).astype(np.float32)
        d[(rng.random(d.shape) < holes) | (v.depth == 0)] = 0
        out.append((PriorView(v.rgb, d.clip(0), cam, v.T_world_camera, view_id=i, seq=100 + i), r))
    return out


def test_fallback_pipeline_runs_every_stage_and_reports():
    pipe = PriorPipeline.from_config(fallback_cfg())
    views = capture()
    priors = []
    for i, (v, r) in enumerate(views):
        ys, xs = np.nonzero(r["object"])
        p = pipe.process(v, (float(xs.mean()), float(ys.mean())) if i == 0 else None)
        priors.append(p)
        assert p.depth.shape == v.shape and p.normals.shape == (*v.shape, 3)
        assert p.object_mask is not None and (p.object_mask & r["object"]).sum() / (p.object_mask | r["object"]).sum() > 0.8
        assert p.report.n_masks == p.masks.shape[0] and p.report.fitted + p.report.fell_back + p.report.empty == p.report.n_masks
        assert set(p.timings_s) == {"mono_depth", "masks", "object_mask", "alignment", "normals"}
        good = (r["depth"] > 0) & (p.depth > 0)
        assert np.median(np.abs(p.depth - r["depth"])[good]) < 0.005
        assert p.summary()["alignment"]["n_masks"] == p.report.n_masks
    g = pipe.lift([v for v, _ in views], priors)
    assert len(g) > 0 and g.is_object.any()


def test_frame_without_sensor_depth_reuses_the_last_global_fit():
    pipe = PriorPipeline.from_config(fallback_cfg())
    (v0, _), (v1, _) = capture()[:2]
    pipe.process(v0)
    empty = PriorView(v1.rgb, np.zeros_like(v1.depth), v1.camera, v1.T_world_camera, view_id="dark")
    p = pipe.process(empty)
    assert p.report.no_sensor_depth and p.report.global_source == "previous"


class TwinMono:
    """A twin's mono-depth model (the MonoDepth Protocol): finds each view's truth by its frame ``seq``."""

    output_kind = "relative_inverse"

    def __init__(self, truths):
        self.truths = truths

    def predict(self, view):
        truth = self.truths[view.seq]
        z = np.where(truth["depth"] > 0, truth["depth"], 10.0)
        D = np.where(truth["instances"] == 2, 1.2 * z + 0.03, 0.9 * z - 0.02)  # per-segment affine errors
        inv = 1.0 / D
        return (inv / inv.max()).astype(np.float32)


class TwinMasks:
    """A twin's masks (MaskGenerator) and object track (ObjectMasker)."""

    def __init__(self, truths):
        self.truths = truths

    def generate(self, view):
        t = self.truths[view.seq]
        return np.stack([t["instances"] == 1, t["instances"] == 2])

    def start(self, view, uv):
        return self.truths[view.seq]["object"]

    def track(self, view):
        return self.truths[view.seq]["object"]


def test_a_twins_prior_models_are_used_and_per_mask_beats_global():
    views = capture()
    truths = {v.seq: r for v, r in views}
    cfg = PriorsConfig()  # types default to "auto": the twin's models when there are any
    pipe = PriorPipeline.from_config(cfg, TwinMono(truths), TwinMasks(truths), TwinMasks(truths))
    assert isinstance(pipe.mono, TwinMono) and isinstance(pipe.masks, TwinMasks)
    for i, (v, r) in enumerate(views):
        p = pipe.process(v, (1.0, 1.0) if i == 0 else None)
        gt = r["depth"] > 0
        err_mask = np.abs(p.depth - r["depth"])[gt].mean()
        err_global = np.abs(p.depth_global - r["depth"])[gt].mean()
        assert err_mask < 0.5 * err_global, (err_mask, err_global)
        assert p.report.conversion == "inverse_fitted" and p.report.object == "fitted"
        assert (p.object_mask == r["object"]).all()  # the twin's object track, not the fallback tracker


def test_auto_without_a_twin_falls_back_and_sim_without_one_is_a_config_error():
    pipe = PriorPipeline.from_config(PriorsConfig())
    assert isinstance(pipe.mono, FallbackMonoDepth) and isinstance(pipe.masks, GraphSegmentMasks)
    for section, other in (("mono_depth", "masks"), ("masks", "mono_depth")):
        cfg = PriorsConfig.model_validate({section: {"type": "sim"}, other: {"type": "fallback"}})
        with pytest.raises(ConfigError, match=f"priors.{section}.type = 'sim': only a twin rig"):
            PriorPipeline.from_config(cfg)


def test_bad_model_file_fails_at_construction_not_on_the_first_frame(tmp_path):
    cfg = PriorsConfig.model_validate({"mono_depth": {"type": "onnx", "model_path": str(tmp_path / "da.onnx")},
                                       "masks": {"type": "fallback"}})
    with pytest.raises(ModelFileError, match="da.onnx"):
        PriorPipeline.from_config(cfg)


def test_onnx_mono_and_sam2_masks_run_through_the_pipeline(tmp_path, sam2_files):
    da = export(ChannelMean(), (torch.zeros(1, 3, 56, 70),), tmp_path / "da.onnx", ["image"], ["depth"])
    cfg = PriorsConfig.model_validate({
        "mono_depth": {"type": "onnx", "model_path": str(da), "input_size": (70, 56), "output_kind": "metric"},
        "masks": {"type": "sam2", "encoder_path": str(sam2_files[0]), "decoder_path": str(sam2_files[1]),
                  "points_per_side": 8},
    })
    pipe = PriorPipeline.from_config(cfg)
    (v, r), (v1, r1) = capture()[:2]
    ys, xs = np.nonzero(r["object"])
    p = pipe.process(v, (float(xs.mean()), float(ys.mean())))
    assert p.masks.shape[0] >= 2 and p.object_mask is not None
    assert (p.object_mask & r["object"]).sum() / (p.object_mask | r["object"]).sum() > 0.8
    p1 = pipe.process(v1)
    assert (p1.object_mask & r1["object"]).sum() / (p1.object_mask | r1["object"]).sum() > 0.8
