"""Camera drivers and the twin prefer the intrinsics file over the factory calibration and refuse a file
written for another serial, naming both serials."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import pytest

from nbs_edge.calibration import files
from nbs_edge.config import CameraConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera


def _intr_file(tmp_path, serial, width, height):
    cam = PinholeCamera(width, height, 0.9 * width, 0.91 * width, width / 2 + 1.5, height / 2 - 0.7,
                        (-0.05, 0.01, 0.0, 0.0))
    return cam, files.atomic_write_json(tmp_path / f"{serial}.json", files.intrinsics_dict(serial, cam, 0.2, 12))


def test_oakd_prefers_the_file_and_refuses_another_serial(tmp_path):
    pytest.importorskip("depthai", reason="depthai (the [oakd] extra) is not installed")
    from nbs_edge.drivers.oakd import OakDCamera
    from nbs_edge.drivers.oakd_calibration import load_calibration
    from nbs_edge.drivers.oakd_host import host_session_factory
    from nbs_edge.drivers.oakd_pipeline import plan_pipeline
    from tests.drivers.driver_test_utils import oakd_calibration_json, write_json

    plan = plan_pipeline(CameraConfig(type="oakd", width=64, height=48, fps=30.0,
                                      options={"frame_timeout_s": 1.5, "reconnect_initial_s": 0.05}))
    factory = host_session_factory(load_calibration(write_json(tmp_path / "eeprom.json", oakd_calibration_json())))
    want, path = _intr_file(tmp_path, "HOST1", 64, 48)

    async def read(cam):
        async with cam:
            return await cam.read(timeout=3.0)

    cam = OakDCamera("oak0", plan, serial="HOST1", session_factory=factory, intrinsics_file=str(path))
    frame = asyncio.run(read(cam))
    assert cam.intrinsics == want and frame.intrinsics == want  # not the eeprom's fx = 1500 * 48 / 1080
    with pytest.raises(DataError) as err:
        OakDCamera("oak0", plan, serial="OTHER", session_factory=factory, intrinsics_file=str(path))
    assert "'HOST1'" in str(err.value) and "'OTHER'" in str(err.value)
    # no serial configured: the device found ("host-only") is checked when it opens
    cam = OakDCamera("oak0", plan, session_factory=factory, intrinsics_file=str(path))
    with pytest.raises(DataError) as err:
        asyncio.run(read(cam))
    assert "'HOST1'" in str(err.value) and "'host-only'" in str(err.value)


class _FakeRealSenseSession:
    """The session interface RealSenseCamera opens (colour profile intrinsics, depth scale, aligner)."""

    def __init__(self, serial, width, height):
        self.serial = serial
        self.depth_scale = 0.001
        self.color_intrinsics = SimpleNamespace(width=width, height=height, fx=500.0, fy=500.0, ppx=width / 2,
                                                ppy=height / 2, coeffs=[0.0] * 5, model="distortion.brown_conrady")
        self.align = None

    def get(self, timeout_s):
        return None

    def close(self):
        pass


def test_realsense_prefers_the_file_and_refuses_another_serial(tmp_path):
    from nbs_edge.drivers.realsense import RealSenseCamera, plan_streams

    plan = plan_streams(CameraConfig(type="realsense", width=64, height=48, fps=30))
    want, path = _intr_file(tmp_path, "RS-7", 64, 48)
    cam = RealSenseCamera("rs0", plan, serial="RS-7", intrinsics_file=str(path),
                          session_factory=lambda p, s: _FakeRealSenseSession("RS-7", 64, 48))
    cam._open_session()
    assert cam.intrinsics == want
    cam = RealSenseCamera("rs0", plan, intrinsics_file=str(path),
                          session_factory=lambda p, s: _FakeRealSenseSession("RS-9", 64, 48))
    with pytest.raises(DataError) as err:
        cam._open_session()
    assert "'RS-7'" in str(err.value) and "'RS-9'" in str(err.value)
    with pytest.raises(DataError, match="'RS-7'.*'RS-8'"):
        RealSenseCamera("rs0", plan, serial="RS-8", intrinsics_file=str(path))


def test_twin_camera_reports_the_file_and_refuses_another_serial(tmp_path):
    from nbs_edge import registry
    from tests.calibration.conftest import calib_config

    cfg = calib_config(64, 48)
    want, path = _intr_file(tmp_path, "sim-camera0", 64, 48)
    cfg.camera.intrinsics_file = str(path)
    cam = registry.create("camera", cfg, {})

    async def read():
        async with cam:
            return await cam.read(timeout=10.0)

    frame = asyncio.run(read())
    assert cam.intrinsics == want and frame.intrinsics == want
    assert cam.world.camera.dist != want.dist  # it still renders through its true lens
    cfg.camera.serial = "SIM-2"
    with pytest.raises(DataError, match="'sim-camera0'.*'SIM-2'"):
        registry.create("camera", cfg, {})
