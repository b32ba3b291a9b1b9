"""Real drivers on device-less backends, for the HAL contract suites.

- OAK-D: depthai's Sync node on a host-only pipeline (``HostSyncSession``), calibration from JSON.
- RealSense: librealsense's software device (skipped where pyrealsense2 cannot load).
- DenseTact: the V4L2 capture path fed by an MJPG AVI file.
- Safety: pyserial ``loop://`` (echoes heartbeats) and the socket twin of the e-stop box.
"""

from __future__ import annotations

import contextlib
import json
import sys
import tempfile
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from nbs_edge.config import CameraConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "drivers"))
from driver_test_utils import (  # noqa: E402
    densetact_calibration_dict,
    oakd_calibration_json,
    write_mjpg_avi,
)


@contextlib.asynccontextmanager
async def _oakd() -> AsyncIterator[Any]:
    from nbs_edge.drivers.oakd import OakDCamera
    from nbs_edge.drivers.oakd_calibration import load_calibration
    from nbs_edge.drivers.oakd_host import host_session_factory
    from nbs_edge.drivers.oakd_pipeline import plan_pipeline

    with tempfile.TemporaryDirectory(prefix="nbs-oakd-") as tmp:
        path = Path(tmp) / "calibration.json"
        path.write_text(json.dumps(oakd_calibration_json()))
        plan = plan_pipeline(CameraConfig(type="oakd", id="oakd-host", width=64, height=48, fps=30.0))
        yield OakDCamera("oakd-host", plan, calibration_file=str(path),
                         session_factory=host_session_factory(load_calibration(path)))


def _realsense() -> Any:
    from nbs_edge.drivers.realsense import RealSenseCamera, plan_streams
    from nbs_edge.drivers.realsense_host import SoftwareRealSenseSession

    plan = plan_streams(CameraConfig(type="realsense", width=64, height=48, fps=30))
    return RealSenseCamera("realsense-software", plan, session_factory=SoftwareRealSenseSession)


@contextlib.asynccontextmanager
async def _densetact() -> AsyncIterator[Any]:
    from nbs_edge.drivers.densetact import DenseTactCalibration, DenseTactSensor

    with tempfile.TemporaryDirectory(prefix="nbs-densetact-") as tmp:
        avi = write_mjpg_avi(Path(tmp) / "gel.avi", 8)
        cal = DenseTactCalibration.from_dict(densetact_calibration_dict())
        yield DenseTactSensor("densetact-file", str(avi), cal, fps=60.0)


def _safety_loop() -> Any:
    from nbs_edge.drivers.safety_serial import SerialSafetyIO

    return SerialSafetyIO("safety-loop", "loop://", heartbeat_period_s=0.02, heartbeat_timeout_s=0.5)


def _safety_twin() -> Any:
    from nbs_edge.sims.safety_twin import SafetyBoxTwin, TwinSafetyIO

    return TwinSafetyIO("safety-twin", SafetyBoxTwin(), heartbeat_period_s=0.02, heartbeat_timeout_s=0.5)


def _have(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:  # not installed, or (pyrealsense2) the system libusb is missing
        return False
    return True


CAMERAS = ([("oakd_host_sync", _oakd)] if _have("depthai") else []) + (
    [("realsense_software", _realsense)] if _have("pyrealsense2") else [])
TACTILES = [("densetact_file", _densetact)]
SAFETY = [("safety_loop", _safety_loop), ("safety_twin", _safety_twin)]
COVERS = {"camera": {"oakd", "realsense"}, "tactile": {"densetact"}, "safety": {"serial", "sim"}}  # the registry backends (kind -> types) these entries implement
