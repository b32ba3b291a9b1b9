"""The DenseTact depth model through onnxruntime: tiny exported models of the real signature."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from nbs_edge.config import TactileConfig
from nbs_edge.errors import ConfigError, DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.priors.onnx_model import ModelFileError
from nbs_edge.touch.depth_model import OnnxTactileDepth, make_tactile_depth
from tests.priors.priors_fixtures import export

CAM = FisheyeCamera(48, 48, 30.0, 30.0, 24.0, 24.0)


def frame(value: int | np.ndarray, camera: FisheyeCamera | None = CAM, seq: int = 0) -> TactileFrame:
    img = np.full((48, 48, 3), value, np.uint8) if np.isscalar(value) else value
    return TactileFrame(img, "cal-1", Provenance.now("dt0", seq), camera)


class Brightness(nn.Module):
    """radial depth = 0.01 + 0.005 * mean channel value (in [0, 1])."""

    def forward(self, image):
        return 0.01 + 0.005 * image.mean(dim=1, keepdim=True)


class WithReference(nn.Module):
    """radial depth = 0.015 - 0.01 * (reference - image) mean: darker than the reference = pressed."""

    def forward(self, image, reference):
        return 0.015 - 0.01 * (reference - image).mean(dim=1)


class Millimetres(nn.Module):
    def forward(self, image):
        return image.mean(dim=1, keepdim=True) * 0 + 12.5


class NegativeDepth(nn.Module):
    def forward(self, image):
        return image.mean(dim=1, keepdim=True) - 2.0


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("tactile")
    x = torch.zeros(1, 3, 32, 32)
    return {
        "fixed32": export(Brightness(), (x,), d / "b.onnx", ["image"], ["depth"]),
        "dynamic": export(Brightness(), (x,), d / "bd.onnx", ["image"], ["depth"],
                          dynamic={"image": {2: "h", 3: "w"}, "depth": {2: "h", 3: "w"}}),
        "reference": export(WithReference(), (x, x), d / "r.onnx", ["image", "reference"], ["depth"]),
        "mm": export(Millimetres(), (x,), d / "mm.onnx", ["image"], ["depth"]),
        "negative": export(NegativeDepth(), (x,), d / "neg.onnx", ["image"], ["depth"]),
    }


def test_fixed_size_model_is_resized_in_and_out(models):
    m = OnnxTactileDepth(str(models["fixed32"]))
    assert not m.needs_reference and m.input_size == (32, 32)
    img = np.zeros((48, 48, 3), np.uint8)
    img[:, 24:] = 255  # right half bright
    d = m.predict(frame(img))
    assert d.shape == (48, 48) and d.dtype == np.float32
    assert d[10, 5] == pytest.approx(0.01, abs=1e-6) and d[10, 44] == pytest.approx(0.015, abs=1e-6)
    assert np.all(d[:, :20] < 0.0125) and np.all(d[:, 28:] > 0.0125)  # no flip, step where it was


def test_dynamic_model_takes_the_frame_as_is(models):
    m = OnnxTactileDepth(str(models["dynamic"]))
    assert m.input_size is None
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (48, 48, 3), dtype=np.uint8)
    expected = 0.01 + 0.005 * img.astype(np.float64).mean(axis=2) / 255
    np.testing.assert_allclose(m.predict(frame(img)), expected, atol=1e-6)


def test_reference_image_goes_to_the_second_input(models):
    m = OnnxTactileDepth(str(models["reference"]))
    assert m.needs_reference
    d = m.predict(frame(100), frame(151))  # 51/255 = 0.2 darker than the reference
    np.testing.assert_allclose(d, 0.015 - 0.01 * 0.2, atol=1e-6)
    with pytest.raises(DataError, match="reference"):
        m.predict(frame(100))
    with pytest.raises(DataError, match="expected 48x48"):
        m.predict(frame(100), TactileFrame(np.zeros((40, 40, 3), np.uint8), "cal-1", Provenance.now("dt0", 1), CAM))


def test_output_scale_and_grey_frames(models):
    m = OnnxTactileDepth(str(models["mm"]), output_scale=0.001)
    grey = TactileFrame(np.full((48, 48), 7, np.uint8), "cal-1", Provenance.now("dt0", 0), CAM)
    np.testing.assert_allclose(m.predict(grey), 0.0125, atol=1e-7)


def test_negative_model_output_is_a_data_error(models):
    with pytest.raises(DataError, match="negative"):
        OnnxTactileDepth(str(models["negative"])).predict(frame(0))


def test_frame_without_calibration_or_of_the_wrong_size_names_sensor_and_shape(models):
    m = OnnxTactileDepth(str(models["dynamic"]))
    with pytest.raises(DataError) as exc:
        m.predict(frame(10, camera=None))
    assert "dt0" in str(exc.value) and "no calibration" in str(exc.value)
    with pytest.raises(DataError) as exc:
        m.predict(TactileFrame(np.zeros((40, 48, 3), np.uint8), "cal-1", Provenance.now("dt0", 3), CAM))
    assert "dt0" in str(exc.value) and "expected 48x48" in str(exc.value) and "40x48" in str(exc.value)


# --------------------------------------------------------------------------- start-up errors


def expect(path, *needles):
    with pytest.raises(ModelFileError) as exc:
        OnnxTactileDepth(str(path))
    for n in needles:
        assert n in str(exc.value), str(exc.value)


def test_missing_file_and_not_onnx_name_file_and_signature(tmp_path):
    expect(tmp_path / "none.onnx", str(tmp_path / "none.onnx"), "does not exist", "image [1, 3, ?, ?]",
           "radial_depth [1, 1, ?, ?]")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model" * 20)
    expect(junk, str(junk), "not a loadable ONNX model", "image [1, 3, ?, ?]")


def test_wrong_signatures_are_refused_at_start_up(tmp_path):
    class Three(nn.Module):
        def forward(self, a, b, c):
            return (a + b + c).mean(1, keepdim=True)

    class Rank3(nn.Module):
        def forward(self, x):
            return x.mean(0, keepdim=True)

    class TwoChannelsOut(nn.Module):
        def forward(self, x):
            return x[:, :2]

    class OtherReference(nn.Module):
        def forward(self, image, reference):
            return image.mean(1, keepdim=True) + reference.mean()

    x = torch.zeros(1, 3, 32, 32)
    expect(export(Three(), (x, x, x), tmp_path / "3.onnx", ["a", "b", "c"], ["d"]), "3 inputs instead of 1 or 2")
    expect(export(Rank3(), (torch.zeros(3, 32, 32),), tmp_path / "r3.onnx", ["x"], ["d"]), "rank 3 instead of 4")
    expect(export(TwoChannelsOut(), (x,), tmp_path / "c2.onnx", ["x"], ["d"]), "size 2 on axis 1 instead of 1")
    expect(export(OtherReference(), (x, torch.zeros(1, 3, 16, 16)), tmp_path / "ref.onnx", ["image", "reference"],
                  ["d"]), "reference input")


def test_no_model_is_a_config_error_for_a_real_sensor_and_the_twin_plugs_in(models):
    with pytest.raises(ConfigError) as exc:
        make_tactile_depth(TactileConfig(type="densetact", id="dt0"))
    assert "tactile.depth_model_path" in str(exc.value) and "dt0" in str(exc.value)

    class Simulated:
        needs_reference = False

        def predict(self, frame, reference=None):
            return np.zeros((48, 48), np.float32)

    sim = Simulated()
    assert make_tactile_depth(TactileConfig(type="sim"), sim) is sim
    m = make_tactile_depth(TactileConfig(type="densetact", depth_model_path=str(models["fixed32"])), sim)
    assert isinstance(m, OnnxTactileDepth)  # a configured model wins over the simulation
