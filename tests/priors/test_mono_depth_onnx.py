"""OnnxMonoDepth through onnxruntime with tiny exported models of the real signatures."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from priors_fixtures import ChannelMean, ChannelMeanPadProbe, Metric3DLike, export
from torch import nn

from nbs_edge.config import MonoDepthConfig
from nbs_edge.geometry import PinholeCamera
from nbs_edge.priors.mono_depth import METRIC3D_DEFAULTS, OnnxMonoDepth
from nbs_edge.priors.onnx_model import ModelFileError
from nbs_edge.priors.views import PriorView

MEAN = np.array([0.485, 0.456, 0.406])
STD = np.array([0.229, 0.224, 0.225])


def view_of(rgb: np.ndarray, fx: float | None = None) -> PriorView:
    H, W = rgb.shape[:2]
    cam = PinholeCamera(W, H, fx or W, fx or W, W / 2, H / 2)
    return PriorView(rgb, np.zeros((H, W), np.float32), cam)


@pytest.fixture(scope="module")
def da_small(tmp_path_factory):
    return export(ChannelMean(), (torch.zeros(1, 3, 56, 70),), tmp_path_factory.mktemp("m") / "da.onnx",
                  ["pixel_values"], ["predicted_depth"])


def test_depth_anything_defaults_and_normalisation(tmp_path):
    path = export(ChannelMean(), (torch.zeros(1, 3, 518, 518),), tmp_path / "da518.onnx", ["image"], ["depth"])
    m = OnnxMonoDepth(MonoDepthConfig(type="onnx", model_path=str(path)))
    assert m.output_kind == "relative_inverse" and m.input_size == (518, 518)
    rgb = np.full((30, 40, 3), (10, 128, 250), np.uint8)
    out = m.predict(view_of(rgb))
    expected = np.mean((np.array([10, 128, 250]) / 255.0 - MEAN) / STD)  # closed form of the tiny model
    assert out.shape == (30, 40) and out.dtype == np.float32
    np.testing.assert_allclose(out, expected, atol=1e-5)


def test_output_is_resized_back_to_the_frame_without_flips(da_small):
    m = OnnxMonoDepth(MonoDepthConfig(type="onnx", model_path=str(da_small), input_size=(70, 56)))
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, 40:] = 255  # right part bright
    rgb[:10, :] = 128  # top band grey
    out = m.predict(view_of(rgb))
    lo = np.mean((0 - MEAN) / STD)
    hi = np.mean((1 - MEAN) / STD)
    grey = np.mean((128 / 255 - MEAN) / STD)
    assert out.shape == (48, 64)
    assert abs(out[30, 5] - lo) < 1e-3 and abs(out[30, 60] - hi) < 1e-3 and abs(out[3, 20] - grey) < 1e-3
    # the step stays where it was (within the resampling blur of 2 px)
    row = out[30]
    assert np.all(row[:37] < (lo + hi) / 2) and np.all(row[43:] > (lo + hi) / 2)


def test_metric3d_style_letterbox_output_choice_and_canonical_focal(tmp_path):
    path = export(Metric3DLike(), (torch.zeros(1, 3, 616, 1064),), tmp_path / "m3d.onnx", ["pixel_values"],
                  ["normal", "predicted_depth"])
    cfg = MonoDepthConfig(model_path=str(path), output_name="predicted_depth", **METRIC3D_DEFAULTS)
    m = OnnxMonoDepth(cfg)
    assert m.output_kind == "metric"
    rgb = np.full((120, 160, 3), 90, np.uint8)
    out = m.predict(view_of(rgb, fx=140.0))
    # letterbox scale = min(1064/160, 616/120) = 5.133; depth = 1 * fx_input / 1000
    scale = min(1064 / 160, 616 / 120)
    np.testing.assert_allclose(out, 140.0 * scale / 1000.0, rtol=2e-3)


def test_letterbox_padding_does_not_leak_into_the_frame(tmp_path):
    path = export(ChannelMeanPadProbe(), (torch.zeros(1, 3, 616, 1064),), tmp_path / "probe.onnx", ["x"], ["d"])
    cfg = MonoDepthConfig(model_path=str(path), **{**METRIC3D_DEFAULTS, "canonical_focal_px": None})
    rgb = np.full((200, 100, 3), 255, np.uint8)  # tall image: padding left and right
    out = OnnxMonoDepth(cfg).predict(view_of(rgb))
    hi = np.mean((1 - MEAN) / STD)
    assert abs(out.min() - hi) < 0.05, out.min()  # padding normalises to 0; none of it in the frame


# --------------------------------------------------------------------------- bad model files at start-up


def expect_error(cfg: MonoDepthConfig, *needles: str) -> None:
    with pytest.raises(ModelFileError) as exc:
        OnnxMonoDepth(cfg)
    msg = str(exc.value)
    for n in needles:
        assert n in msg, msg


def test_missing_file_names_file_and_signature(tmp_path):
    p = tmp_path / "nope.onnx"
    expect_error(MonoDepthConfig(model_path=str(p)), str(p), "does not exist", "[1, 3, 518, 518]")
    expect_error(MonoDepthConfig(model_path=None), "no model file configured")


def test_not_onnx_is_refused(tmp_path):
    p = tmp_path / "weights.onnx"
    p.write_bytes(b"\x89PNG this is not a model" * 10)
    expect_error(MonoDepthConfig(model_path=str(p)), str(p), "not a loadable ONNX model", "[1, 3, 518, 518]")


def test_wrong_input_size_rank_and_dtype_are_refused(tmp_path, da_small):
    expect_error(MonoDepthConfig(model_path=str(da_small)), str(da_small), "size 56 on axis 2 instead of 518")

    class Rank3(nn.Module):
        def forward(self, x):
            return x.mean(0, keepdim=True)

    p3 = export(Rank3(), (torch.zeros(3, 518, 518),), tmp_path / "r3.onnx", ["x"], ["d"])
    expect_error(MonoDepthConfig(model_path=str(p3)), "rank 3 instead of 4")

    class IntInput(nn.Module):
        def forward(self, x):
            return x.float().mean(1)

    pi = export(IntInput(), (torch.zeros(1, 3, 518, 518, dtype=torch.int64),), tmp_path / "int.onnx", ["x"], ["d"])
    expect_error(MonoDepthConfig(model_path=str(pi)), "type tensor(int64)")

    class Flat(nn.Module):
        def forward(self, x):
            return x.mean(1).flatten(1)

    pf = export(Flat(), (torch.zeros(1, 3, 518, 518),), tmp_path / "flat.onnx", ["x"], ["d"])
    expect_error(MonoDepthConfig(model_path=str(pf)), "rank 2 instead of 3")
    expect_error(MonoDepthConfig(model_path=str(da_small), input_size=(70, 56), output_name="depth"),
                 "no output named 'depth'")


def test_dynamic_input_dims_take_the_config_size(tmp_path):
    path = export(ChannelMean(), (torch.zeros(1, 3, 56, 70),), tmp_path / "dyn.onnx", ["x"], ["d"],
                  dynamic={"x": {2: "h", 3: "w"}, "d": {1: "h", 2: "w"}})
    m = OnnxMonoDepth(MonoDepthConfig(model_path=str(path), input_size=(42, 28)))
    out = m.predict(view_of(np.full((20, 30, 3), 255, np.uint8)))
    np.testing.assert_allclose(out, np.mean((1 - MEAN) / STD), atol=1e-5)


def test_missing_cuda_provider_falls_back_to_cpu_with_a_warning(da_small, caplog):
    cfg = MonoDepthConfig(model_path=str(da_small), input_size=(70, 56),
                          providers=["CUDAExecutionProvider", "CPUExecutionProvider"])
    import onnxruntime as ort

    with caplog.at_level(logging.WARNING):
        m = OnnxMonoDepth(cfg)
    assert "CPUExecutionProvider" in m.providers
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        assert m.providers == ["CPUExecutionProvider"]
        assert any("CUDAExecutionProvider is not available" in r.getMessage() for r in caplog.records)
