"""OakDCamera end to end on a host-only depthai session: frames, provenance, reconnect, typed errors."""

from __future__ import annotations

import time

import numpy as np
import pytest
from driver_test_utils import oakd_calibration_json, run, wait_until, write_json

dai = pytest.importorskip("depthai", reason="depthai (the [oakd] extra) is not installed")

from nbs_edge import registry  # noqa: E402
from nbs_edge.config import CameraConfig, parse_config  # noqa: E402
from nbs_edge.drivers.oakd import IntrinsicsUnknownError, OakDCamera  # noqa: E402
from nbs_edge.drivers.oakd_calibration import load_calibration  # noqa: E402
from nbs_edge.drivers.oakd_host import HostSyncSession, host_session_factory, synthetic_scene  # noqa: E402
from nbs_edge.drivers.oakd_pipeline import plan_pipeline  # noqa: E402
from nbs_edge.errors import DeviceOperationError, DeviceUnavailableError, NotConnectedError  # noqa: E402
from nbs_edge.hal import RgbdCamera  # noqa: E402


def small_plan(**options):
    base = {"frame_timeout_s": 1.5, "reconnect_initial_s": 0.05, "reconnect_max_s": 0.2}
    return plan_pipeline(CameraConfig(type="oakd", width=64, height=48, fps=30.0, options=base | options))


@pytest.fixture
def calib_path(tmp_path):
    return write_json(tmp_path / "oakd.json", oakd_calibration_json())


def test_reads_synchronised_frames_with_calibrated_intrinsics(calib_path):
    sessions: list[HostSyncSession] = []
    plan = small_plan()
    cam = OakDCamera("oak0", plan, serial="HOST1",
                     session_factory=host_session_factory(load_calibration(calib_path), sessions=sessions))

    async def scenario():
        with pytest.raises(IntrinsicsUnknownError):
            _ = cam.intrinsics
        async with cam:
            assert isinstance(cam, RgbdCamera)
            f1 = await cam.read(timeout=3.0)
            f2 = await cam.read(timeout=3.0)
        return f1, f2

    t0 = time.monotonic_ns()
    f1, f2 = run(scenario())
    assert sessions[0].serial == "HOST1"
    K = cam.intrinsics  # 1920x1080 -> 64x48: height limits, s = 48 / 1080, crop (1920 s - 64) / 2 in x
    s = 48 / 1080
    assert np.allclose([K.fx, K.fy, K.cx, K.cy], [1500 * s, 1500 * s, 962 * s - (1920 * s - 64) / 2, 538 * s])
    assert f1.intrinsics == K and f1.color.shape == (48, 64, 3)
    rgb, depth = synthetic_scene(plan)(0)
    assert f1.depth.dtype == np.float32 and f1.depth.max() <= 0.8 + 1e-3
    assert np.count_nonzero(f1.depth == 0) == np.count_nonzero(depth == 0)
    assert f2.provenance.seq == f1.provenance.seq + 1
    assert f2.provenance.t_device_ns > f1.provenance.t_device_ns
    assert t0 <= f1.provenance.t_host_ns <= f2.provenance.t_host_ns <= time.monotonic_ns()


def test_usb_drop_reconnects_with_backoff(calib_path):
    sessions: list[HostSyncSession] = []
    cam = OakDCamera("oak0", small_plan(), calibration_file=str(calib_path),
                     session_factory=host_session_factory(load_calibration(calib_path), sessions=sessions))

    async def scenario():
        async with cam:
            await cam.read(timeout=3.0)
            sessions[-1].inject_disconnect()
            await wait_until(lambda: cam.reconnects >= 1, 5.0, "a reconnect")
            assert "X_LINK_ERROR" in str(cam.last_error) and isinstance(cam.last_error, DeviceOperationError)
            frame = await cam.read(timeout=3.0)
            assert frame.provenance.seq > 1
        assert len(sessions) == 2

    run(scenario())


def test_reconnect_retries_while_the_device_is_gone(calib_path):
    calib = load_calibration(calib_path)
    state = {"opens": 0, "fail_from": 2, "fail_until": 4}
    sessions: list[HostSyncSession] = []

    def flaky(plan, serial):
        state["opens"] += 1
        if state["fail_from"] <= state["opens"] < state["fail_until"]:
            raise RuntimeError("No available devices (simulated)")
        return host_session_factory(calib, sessions=sessions)(plan, serial)

    cam = OakDCamera("oak0", small_plan(), session_factory=flaky)

    async def scenario():
        async with cam:
            await cam.read(timeout=3.0)
            sessions[-1].inject_disconnect()
            await wait_until(lambda: cam.reconnects >= 1, 5.0, "a reconnect after two failed opens")
            await cam.read(timeout=3.0)
        assert state["opens"] >= 4  # opens 2 and 3 failed, a later one succeeded

    run(scenario())


def test_unsynchronised_pairs_are_dropped(calib_path):
    calib = load_calibration(calib_path)
    loose = small_plan(sync_threshold_ms=15.0)
    strict = small_plan(sync_threshold_ms=2.0)

    def lagging(plan, serial):  # the device pairs loosely; the driver demands 2 ms
        return HostSyncSession(loose, calib, synthetic_scene(loose), depth_lag_ns=5_000_000)

    cam = OakDCamera("oak0", strict, session_factory=lagging)

    async def scenario():
        async with cam:
            await wait_until(lambda: cam.dropped_unsynced >= 3, 3.0, "dropped pairs")
            with pytest.raises(TimeoutError):
                await cam.read(timeout=0.2)

    run(scenario())


def test_connect_errors_are_typed():
    async def scenario():
        def no_device(plan, serial):
            raise DeviceUnavailableError(f"OAK-D with serial '{serial}' not found (available: none)")

        cam = OakDCamera("oak0", small_plan(), serial="1844", session_factory=no_device)
        with pytest.raises(DeviceUnavailableError, match="1844"):
            await cam.connect()
        with pytest.raises(NotConnectedError):
            await cam.read(1.0)

        def vendor_boom(plan, serial):
            raise RuntimeError("X_LINK_DEVICE_NOT_FOUND")

        cam2 = OakDCamera("oak0", small_plan(), session_factory=vendor_boom)
        with pytest.raises(DeviceOperationError, match="X_LINK_DEVICE_NOT_FOUND"):
            await cam2.connect()

    run(scenario())


def test_real_sdk_reports_a_missing_serial():
    async def scenario():
        cam = OakDCamera("oak0", small_plan(), serial="NBS-NO-SUCH-OAK")
        with pytest.raises(DeviceUnavailableError, match="NBS-NO-SUCH-OAK"):
            await cam.connect()

    run(scenario())


def test_registry_from_config_and_probe(calib_path):
    cfg = parse_config({"camera": {"type": "oakd", "serial": "184430", "width": 640, "height": 360,
                                   "calibration_file": str(calib_path), "options": {"stereo_preset": "ROBOTICS"}}})
    cam = registry.create("camera", cfg, {})
    assert isinstance(cam, OakDCamera) and cam.serial == "184430"
    assert cam.intrinsics.size == (640, 360) and np.isclose(cam.intrinsics.fx, 500.0)
    res = registry.probe(registry.find_backend("camera", "oakd"))
    assert res.usable and res.devices == [] and "no OAK-D" in res.reason
