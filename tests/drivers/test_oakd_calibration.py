"""OAK-D calibration from a JSON file through depthai's CalibrationHandler: intrinsics and metric extrinsics."""

from __future__ import annotations

import numpy as np
import pytest
from driver_test_utils import oakd_calibration_json, write_json

dai = pytest.importorskip("depthai", reason="depthai (the [oakd] extra) is not installed")

from nbs_edge.drivers.oakd_calibration import (  # noqa: E402
    color_intrinsics,
    extrinsics_m,
    load_calibration,
)
from nbs_edge.errors import DataError  # noqa: E402


@pytest.fixture
def calib(tmp_path):
    return load_calibration(write_json(tmp_path / "oakd.json", oakd_calibration_json()))


def test_same_aspect_matches_depthai(calib):
    for w, h in ((640, 360), (1280, 720), (1920, 1080)):
        ours = color_intrinsics(calib, "CAM_A", w, h)
        theirs = np.asarray(calib.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, w, h))
        assert np.allclose(ours.K, theirs, atol=1e-6), (w, h)
        assert (ours.width, ours.height, ours.dist) == (w, h, ())


def test_other_aspect_is_scale_to_cover_then_centre_crop(calib):
    """Reference: map a full-resolution pixel through the resize and crop by hand."""
    cam = color_intrinsics(calib, "CAM_A", 640, 480)
    s = 480 / 1080  # height limits: 1920 * s = 853.3 wide, crop (853.3 - 640) / 2 from each side
    crop_x = (1920 * s - 640) / 2
    pts = np.array([[0.1, -0.05, 1.0], [-0.2, 0.1, 0.7], [0.0, 0.0, 2.0]])
    full_uv = np.stack([1500 * pts[:, 0] / pts[:, 2] + 962, 1500 * pts[:, 1] / pts[:, 2] + 538], axis=-1)
    want = full_uv * s - [crop_x, 0.0]
    got, _ = cam.project(pts)
    assert np.allclose(got, want, atol=1e-9)


def test_extrinsics_are_metres(calib):
    T = extrinsics_m(calib, "CAM_B", "CAM_C")
    assert T.dtype == np.float64 and T.shape == (4, 4)
    assert np.allclose(T[:3, 3], [-0.075, 0.0, 0.0])
    ref = np.asarray(calib.getCameraExtrinsics(dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C,
                                               unit=dai.LengthUnit.METER))
    assert np.allclose(T, ref)
    chained = extrinsics_m(calib, "CAM_B", "CAM_A")
    assert np.allclose(chained[:3, 3], [-0.0375, 0.0, 0.0])  # -7.5 cm + 3.75 cm


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_calibration(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(DataError, match=r"bad\.json: not valid JSON"):
        load_calibration(bad)
    with pytest.raises(DataError, match=r"empty\.json: field 'cameraData'"):
        load_calibration(write_json(tmp_path / "empty.json", {"cameraData": []}))
    broken = oakd_calibration_json()
    broken["cameraData"][0][1]["intrinsicMatrix"] = "three by three"
    with pytest.raises(DataError, match=r"broken\.json: depthai rejected"):
        load_calibration(write_json(tmp_path / "broken.json", broken))


def test_missing_socket_is_named(tmp_path):
    data = oakd_calibration_json()
    data["cameraData"] = data["cameraData"][1:]  # no colour camera
    calib = load_calibration(write_json(tmp_path / "mono.json", data))
    with pytest.raises(DataError, match="no intrinsics for camera socket CAM_A"):
        color_intrinsics(calib, "CAM_A", 640, 360)
    with pytest.raises(DataError, match="unknown OAK-D camera socket 'CAM_Z'"):
        color_intrinsics(calib, "CAM_Z", 640, 360)
