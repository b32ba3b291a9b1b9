"""Real-hardware tests, opt-in: ``pytest tests/drivers --hil=oakd:SERIAL --hil=densetact:/dev/v4l/by-id/...
--hil=safety:/dev/ttyACM0 --hil=realsense:SERIAL``. Skipped with the reason otherwise.

DenseTact uses ``$NBS_HIL_DENSETACT_CALIBRATION`` (its calibration JSON) when set, else a nominal
centred calibration.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from driver_test_utils import densetact_calibration_dict, run

from nbs_edge.config import CameraConfig
from nbs_edge.hal import SafetyEventKind


@pytest.mark.hil("oakd")
def test_oakd_streams_aligned_metric_depth(hil_target):
    from nbs_edge.drivers.oakd import OakDCamera
    from nbs_edge.drivers.oakd_pipeline import plan_pipeline

    cam = OakDCamera("oak-hil", plan_pipeline(CameraConfig(type="oakd", width=640, height=400, fps=15.0)),
                     serial=hil_target)

    async def scenario():
        async with cam:
            frames = [await cam.read(timeout=10.0) for _ in range(10)]
        return frames

    frames = run(scenario(), timeout=60.0)
    K = cam.intrinsics
    assert K.size == (640, 400) and 200 < K.fx < 1200
    dts = np.diff([f.provenance.t_device_ns for f in frames]) * 1e-9
    assert np.all(dts > 0) and abs(np.median(dts) - 1 / 15) < 0.02
    valid = np.concatenate([f.depth[f.depth > 0] for f in frames])
    assert valid.size > 0.2 * frames[0].depth.size and 0.1 < np.median(valid) < 10.0


@pytest.mark.hil("realsense")
def test_realsense_streams_aligned_metric_depth(hil_target):
    from nbs_edge.drivers.realsense import RealSenseCamera, plan_streams

    cam = RealSenseCamera("rs-hil", plan_streams(CameraConfig(type="realsense", width=640, height=480, fps=30)),
                          serial=hil_target)

    async def scenario():
        async with cam:
            return [await cam.read(timeout=5.0) for _ in range(10)]

    frames = run(scenario(), timeout=60.0)
    valid = np.concatenate([f.depth[f.depth > 0] for f in frames])
    assert valid.size > 0.2 * frames[0].depth.size and 0.1 < np.median(valid) < 10.0
    assert cam.intrinsics.size == (640, 480)


@pytest.mark.hil("densetact")
def test_densetact_captures_at_30fps(hil_target, tmp_path):
    from nbs_edge.drivers.densetact import DenseTactCalibration, DenseTactSensor

    path = os.environ.get("NBS_HIL_DENSETACT_CALIBRATION")
    cal = DenseTactCalibration.load(path) if path else DenseTactCalibration.from_dict(
        densetact_calibration_dict(center=[512.0, 384.0]))
    sensor = DenseTactSensor("dt-hil", hil_target, cal)

    async def scenario():
        async with sensor:
            t0 = time.monotonic()
            frames = [await sensor.read(timeout=2.0) for _ in range(30)]
            return frames, time.monotonic() - t0

    frames, elapsed = run(scenario(), timeout=30.0)
    assert 0.7 < elapsed < 1.6  # 30 frames at 30 fps
    assert frames[-1].image.shape == (cal.crop_size, cal.crop_size, 3)
    assert frames[-1].image[cal.mask()].mean() > 5  # the gel is lit


@pytest.mark.hil("safety")
def test_safety_box_heartbeat_and_estop(hil_target):
    """Needs a person: press and release the e-stop within 20 s when asked."""
    from nbs_edge.drivers.safety_serial import SerialSafetyIO

    box = SerialSafetyIO("safety-hil", hil_target)

    async def scenario():
        async with box:
            assert box.heartbeat_alive, "the box does not echo heartbeats"
            print("\n>>> press the e-stop, then release it")
            kinds = set()
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not {SafetyEventKind.ESTOP_PRESSED,
                                                        SafetyEventKind.ESTOP_RELEASED} <= kinds:
                kinds.add((await box.read(timeout=20.0)).kind)
            assert SafetyEventKind.ESTOP_PRESSED in kinds and SafetyEventKind.ESTOP_RELEASED in kinds
            assert box.protocol_errors == 0

    run(scenario(), timeout=40.0)
