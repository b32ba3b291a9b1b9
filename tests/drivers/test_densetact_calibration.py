"""DenseTact calibration file: loading, validation errors naming file and field, crop and mask geometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from driver_test_utils import DT_CENTER, DT_RADIUS, densetact_calibration_dict, gel_frame, write_json

from nbs_edge.drivers.densetact import DenseTactCalibration, crop_and_mask
from nbs_edge.hal.errors import DataError


def test_load_round_trip(tmp_path):
    path = write_json(tmp_path / "dt.json", densetact_calibration_dict())
    cal = DenseTactCalibration.load(path)
    assert cal.calibration_id == "dt-test-0001"
    assert cal.crop_origin == (200, 60)
    assert DenseTactCalibration.from_dict(cal.to_dict()) == cal


@pytest.mark.parametrize("change, field", [
    ({"calibration_id": ""}, "calibration_id"),
    ({"calibration_id": 7}, "calibration_id"),
    ({"radius": "big"}, "radius"),
    ({"radius": 400.0}, "radius"),
    ({"crop_size": 800}, "crop_size"),
    ({"crop_size": 640.5}, "crop_size"),
    ({"center": [100.0, 384.0]}, "center"),
    ({"center": [512.0]}, "center"),
    ({"center": [512.0, float("nan")]}, "center"),
    ({"exposure": -1}, "exposure"),
    ({"image_size": [1024, True]}, "image_size"),
    ({"fisheye": {"fx": 380.0, "fy": 380.0, "cx": 512.0, "cy": 384.0, "k": [0, 0]}}, "'k'"),
    ({"fisheye": {"fx": -1.0, "fy": 380.0, "cx": 512.0, "cy": 384.0, "k": [0, 0, 0, 0]}}, "fisheye"),
    ({"fisheye": {"fy": 380.0, "cx": 512.0, "cy": 384.0, "k": [0, 0, 0, 0]}}, "'fx'"),
])
def test_bad_fields_name_file_and_field(tmp_path, change, field):
    path = write_json(tmp_path / "bad.json", densetact_calibration_dict(**change))
    with pytest.raises(DataError) as err:
        DenseTactCalibration.load(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_missing_field_and_corrupt_file(tmp_path):
    d = densetact_calibration_dict()
    del d["radius"]
    with pytest.raises(DataError, match="missing field 'radius'"):
        DenseTactCalibration.load(write_json(tmp_path / "a.json", d))
    corrupt = tmp_path / "b.json"
    corrupt.write_bytes(b'{"calibration_id": "x", "radi')
    with pytest.raises(DataError, match=r"b\.json: not valid JSON"):
        DenseTactCalibration.load(corrupt)
    with pytest.raises(DataError, match="not found"):
        DenseTactCalibration.load(tmp_path / "nope.json")
    with pytest.raises(DataError, match="JSON object"):
        DenseTactCalibration.load(write_json(tmp_path / "c.json", [1, 2]))


def test_mask_matches_opencv_circle():
    cal = DenseTactCalibration.from_dict(densetact_calibration_dict())
    mask = cal.mask()
    ref = np.zeros((640, 640), np.uint8)
    # cv2.circle with 4 fractional bits: centre in pixel-index coordinates = centre - 0.5
    shift = 4
    c = (int(round((DT_CENTER[0] - 200 - 0.5) * 16)), int(round((DT_CENTER[1] - 60 - 0.5) * 16)))
    cv2.circle(ref, c, int(round(DT_RADIUS * 16)), 1, thickness=-1, lineType=cv2.LINE_8, shift=shift)
    ref = ref.astype(bool)
    disagree = mask ^ ref
    assert disagree.sum() < 0.01 * ref.sum()
    # disagreements only on the rim
    v, u = np.nonzero(disagree)
    r = np.hypot(u + 0.5 - (DT_CENTER[0] - 200), v + 0.5 - (DT_CENTER[1] - 60))
    assert np.all(np.abs(r - DT_RADIUS) < 1.5)
    assert abs(mask.sum() - np.pi * DT_RADIUS**2) < 0.002 * np.pi * DT_RADIUS**2


def test_crop_and_mask_selects_the_window_and_zeroes_outside():
    cal = DenseTactCalibration.from_dict(densetact_calibration_dict())
    frame = np.random.default_rng(0).integers(0, 256, (768, 1024, 3), dtype=np.uint8)
    out = crop_and_mask(frame, cal)
    assert out.shape == (640, 640, 3) and out.dtype == np.uint8
    mask = cal.mask()
    want = frame[60:700, 200:840, ::-1]  # BGR -> RGB, crop origin (200, 60)
    assert np.array_equal(out[mask], want[mask])
    assert not out[~mask].any()
    with pytest.raises(DataError, match="expects 1024x768"):
        crop_and_mask(gel_frame(0, 640, 480), cal)


def test_cropped_camera_projects_shifted_by_the_crop_origin():
    cal = DenseTactCalibration.from_dict(densetact_calibration_dict())
    pts = np.random.default_rng(1).normal(size=(50, 3)) * [0.01, 0.01, 0.002] + [0, 0, 0.02]
    full, _ = cal.fisheye.project(pts)
    crop, _ = cal.cropped_camera().project(pts)
    assert np.allclose(full - crop, [200, 60])
    cam = cal.cropped_camera()
    assert (cam.width, cam.height) == (640, 640)
