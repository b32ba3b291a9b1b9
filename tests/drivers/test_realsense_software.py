"""RealSenseCamera on librealsense's software device: rs.align to colour, depth scale, stream intrinsics."""

from __future__ import annotations

import numpy as np
import pytest
from driver_test_utils import run, wait_until

from nbs_edge.config import CameraConfig
from nbs_edge.drivers.realsense import RealSenseCamera, RealSenseSession, pinhole_from_rs, plan_streams
from nbs_edge.errors import DataError, DeviceOperationError, DeviceUnavailableError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal import RgbdCamera

try:
    import pyrealsense2 as rs
except ImportError as exc:  # ModuleNotFoundError, or the system libusb missing
    pytest.skip(f"pyrealsense2 not usable here: {exc}", allow_module_level=True)

from nbs_edge.drivers.realsense_host import SoftwareRealSenseSession  # noqa: E402

PLAN = plan_streams(CameraConfig(type="realsense", width=64, height=48, fps=30,
                                 options={"frame_timeout_s": 1.5, "reconnect_initial_s": 0.05}))


def step_scene(i: int):
    rgb = np.full((48, 64, 3), (i * 7) % 256, np.uint8)
    depth = np.full((48, 64), 1000, np.uint16)
    depth[:, 32:] = 1500
    depth[:4] = 0
    return rgb, depth


def test_identical_cameras_align_to_the_raw_depth_times_scale():
    cam_model = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)

    def factory(plan, serial):
        return SoftwareRealSenseSession(plan, serial, step_scene, color_camera=cam_model, depth_camera=cam_model,
                                        depth_units=0.0005)

    cam = RealSenseCamera("rs0", PLAN, session_factory=factory)

    async def scenario():
        async with cam:
            assert isinstance(cam, RgbdCamera)
            return [await cam.read(timeout=3.0) for _ in range(3)]

    frames = run(scenario())
    raw = step_scene(0)[1].astype(np.float32) * np.float32(0.0005)
    for f in frames:
        assert f.depth.dtype == np.float32
        # the aligner splats depth pixels into colour: where it wrote a value, it is the raw depth times
        # the scale (away from the step edge); its rounding leaves a few holes (0 = no reading)
        for cols in (slice(4, 28), slice(36, 60)):
            got, want = f.depth[8:40, cols], raw[8:40, cols]
            hit = got > 0
            assert hit.mean() > 0.9
            assert np.allclose(got[hit], want[hit], rtol=1e-6)
        assert np.all(f.depth[:3] == 0)
    assert cam.intrinsics == cam_model
    assert frames[1].provenance.seq == frames[0].provenance.seq + 1
    assert frames[1].provenance.t_device_ns > frames[0].provenance.t_device_ns


def test_wider_depth_camera_is_resampled_into_colour():
    color = PinholeCamera.from_fov(64, 48, 60.0)
    depth_cam = PinholeCamera.from_fov(64, 48, 90.0)

    def plane(i):
        return np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 700, np.uint16)

    cam = RealSenseCamera("rs0", PLAN, session_factory=lambda p, s: SoftwareRealSenseSession(
        p, s, plane, color_camera=color, depth_camera=depth_cam))

    async def scenario():
        async with cam:
            return await cam.read(timeout=3.0)

    f = run(scenario())
    valid = f.depth > 0
    assert valid[4:-4, 4:-4].all()  # the wider depth view covers the colour view
    assert np.allclose(f.depth[valid], 0.7, atol=1e-4)  # a fronto-parallel plane keeps its z
    assert np.allclose(f.intrinsics.K, color.K, rtol=1e-6)  # rs.intrinsics holds float32


def test_usb_drop_reconnects():
    sessions: list[SoftwareRealSenseSession] = []

    def factory(plan, serial):
        sessions.append(SoftwareRealSenseSession(plan, serial))
        return sessions[-1]

    cam = RealSenseCamera("rs0", PLAN, serial="SW-1", session_factory=factory)

    async def scenario():
        async with cam:
            await cam.read(timeout=3.0)
            sessions[-1].inject_disconnect()
            await wait_until(lambda: cam.reconnects >= 1, 5.0, "a reconnect")
            assert isinstance(cam.last_error, DeviceOperationError) and "USB drop" in str(cam.last_error)
            await cam.read(timeout=3.0)

    run(scenario())
    assert [s.serial for s in sessions] == ["SW-1", "SW-1"]


def test_profile_size_mismatch_is_refused():
    other = plan_streams(CameraConfig(type="realsense", width=32, height=24, fps=30))

    async def scenario():
        cam = RealSenseCamera("rs0", PLAN, session_factory=lambda p, s: SoftwareRealSenseSession(other, s))
        with pytest.raises(DataError, match="colour profile is 32x24, configured 64x48"):
            await cam.connect()

    run(scenario())


def test_pinhole_from_rs_intrinsics():
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = 640, 480, 610.5, 611.0, 321.2, 239.4
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = [0.1, -0.05, 0.001, 0.002, 0.01]
    cam = pinhole_from_rs(intr)
    assert (cam.width, cam.fx, cam.cy) == (640, 610.5, pytest.approx(239.4))
    assert np.allclose(cam.dist, [0.1, -0.05, 0.001, 0.002, 0.01])
    intr.model = rs.distortion.kannala_brandt4
    with pytest.raises(DataError, match="unsupported distortion model"):
        pinhole_from_rs(intr)


def test_real_session_without_a_device():
    with pytest.raises(DeviceUnavailableError, match="NBS-NO-RS"):
        RealSenseSession(PLAN, "NBS-NO-RS")
    probe = RealSenseCamera.probe()
    assert probe.usable and probe.devices == []
