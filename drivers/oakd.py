"""Luxonis OAK-D RGB-D camera through depthai 3.x (``pip install 'nbs-edge[oakd]'``).

Colour and stereo depth aligned to colour at ``camera.width x camera.height`` and ``camera.fps``,
paired by a Sync node on the device; depth float32 metres (0 = none); intrinsics from the
device calibration (or ``camera.calibration_file``) for the output size, or, preferred over both,
``camera.intrinsics_file`` (``nbs-edge calibrate intrinsics``; refused for another serial); provenance
``t_device_ns`` = colour frame device timestamp, ``t_host_ns`` = monotonic arrival time.
The device is chosen by ``camera.serial``. A worker thread owns every blocking depthai call; a
USB drop closes the session and reopens it with exponential back-off, and vendor exceptions
become typed errors (``last_error``), never escaping the thread.
"""

from __future__ import annotations

import datetime
import logging
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from nbs_edge.drivers.calibration_file import camera_intrinsics_file, check_intrinsics_serial
from nbs_edge.drivers.oakd_calibration import (
    color_intrinsics,
    intrinsics_from_frame,
    load_calibration,
    require_depthai,
)
from nbs_edge.drivers.oakd_pipeline import (
    OakDPlan,
    build_pipeline,
    convert_group,
    plan_pipeline,
    timedelta_ns,
)
from nbs_edge.drivers.session_camera import IntrinsicsUnknownError, SessionCamera
from nbs_edge.errors import (
    DataError,
    DeviceInitError,
    DeviceOperationError,
    DeviceUnavailableError,
    MissingExtraError,
)
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.probe import ProbeResult

log = logging.getLogger(__name__)


class OakDSession(Protocol):
    serial: str
    calibration: Any  # dai.CalibrationHandler

    def get(self, timeout_s: float) -> Any | None: ...  # a dai.MessageGroup, None on timeout

    def close(self) -> None: ...


SessionFactory = Callable[[OakDPlan, "str | None"], OakDSession]


def available_serials() -> list[str]:
    dai = require_depthai()
    return [info.getDeviceId() for info in dai.Device.getAllAvailableDevices()]


class DeviceSession:
    """A started depthai pipeline on one physical device."""

    def __init__(self, plan: OakDPlan, serial: str | None) -> None:
        dai = require_depthai()
        if serial:
            found, info = dai.Device.getDeviceById(serial)
            if not found:
                raise DeviceUnavailableError(f"OAK-D with serial '{serial}' not found (available: "
                                             f"{', '.join(available_serials()) or 'none'})")
        else:
            devices = dai.Device.getAllAvailableDevices()
            if not devices:
                raise DeviceUnavailableError("no OAK-D device found (set camera.serial to choose one)")
            info = devices[0]
        try:
            self.device = dai.Device(info)
        except RuntimeError as exc:
            raise DeviceInitError(f"OAK-D '{info.getDeviceId()}': cannot open the device: {exc}") from exc
        try:
            self.serial = self.device.getDeviceId()
            self.calibration = self.device.readCalibration()
            self.pipeline = dai.Pipeline(self.device)
            self._queue = build_pipeline(self.pipeline, plan)
            self.pipeline.start()
        except Exception as exc:
            self.device.close()
            raise DeviceInitError(f"OAK-D '{info.getDeviceId()}': pipeline did not start: {exc}") from exc

    def get(self, timeout_s: float) -> Any | None:
        if not self.pipeline.isRunning() or self.device.isClosed():
            raise DeviceOperationError(f"OAK-D '{self.serial}': device link lost")
        return self._queue.get(datetime.timedelta(seconds=timeout_s))

    def close(self) -> None:
        try:
            self.pipeline.stop()
        finally:
            self.device.close()


class OakDCamera(SessionCamera):
    """HAL ``RgbdCamera`` for the OAK-D family."""

    vendor = "OAK-D"

    def __init__(self, device_id: str, plan: OakDPlan, serial: str | None = None,
                 calibration_file: str | None = None, session_factory: SessionFactory | None = None,
                 intrinsics_file: str | None = None) -> None:
        o = plan.options
        super().__init__(device_id, o.frame_timeout_s, (o.reconnect_initial_s, o.reconnect_max_s))
        self.plan = plan
        self.serial = serial
        self.intrinsics_file = intrinsics_file
        self._factory: SessionFactory = session_factory or DeviceSession
        self._file_calibration = load_calibration(calibration_file) if calibration_file else None
        if intrinsics_file:
            check_intrinsics_serial(intrinsics_file, serial, f"OAK-D '{device_id}'")
        elif self._file_calibration is not None:
            self._intrinsics = self._intrinsics_from(self._file_calibration, str(calibration_file))
        self._device_intrinsics_checked = False
        self.dropped_unsynced = 0

    @classmethod
    def from_config(cls, cfg: Any, context: dict[str, Any]) -> OakDCamera:
        cam = cfg.camera
        return cls(cam.id, plan_pipeline(cam), cam.serial, cam.calibration_file, intrinsics_file=cam.intrinsics_file)

    @classmethod
    def probe(cls) -> ProbeResult:
        try:
            serials = available_serials()
        except MissingExtraError as exc:
            return ProbeResult(False, str(exc))
        except RuntimeError as exc:
            return ProbeResult(False, f"depthai device search failed: {exc}")
        return ProbeResult(True, "" if serials else "no OAK-D found", serials)

    def _intrinsics_from(self, calibration: Any, source: str) -> PinholeCamera:
        o = self.plan.options
        return color_intrinsics(calibration, o.color_socket, self.plan.width, self.plan.height, source,
                                with_distortion=not o.undistort_color)

    def _open_session(self) -> OakDSession:
        session = self._factory(self.plan, self.serial)
        try:
            if self.intrinsics_file:
                self._intrinsics = camera_intrinsics_file(self.intrinsics_file, session.serial, self.plan.width,
                                                          self.plan.height, f"OAK-D '{session.serial}'")
            elif self._file_calibration is None:
                self._intrinsics = self._intrinsics_from(session.calibration, f"OAK-D '{session.serial}' eeprom")
        except DataError:
            session.close()
            raise
        self.serial = self.serial or session.serial
        return session

    def _convert(self, group: Any) -> tuple[np.ndarray, np.ndarray, int | None] | None:
        pair = convert_group(group, self.plan)
        if pair.skew_ns > timedelta_ns(self.plan.sync_threshold):
            self.dropped_unsynced += 1
            return None
        if not self._device_intrinsics_checked:
            self._adopt_device_intrinsics(pair.color_frame)
        return pair.color, pair.depth, pair.t_device_ns

    def _adopt_device_intrinsics(self, color_frame: Any) -> None:
        """Prefer the intrinsics the device attaches to its frames (exact for its crop/undistortion)."""
        self._device_intrinsics_checked = True
        dev = intrinsics_from_frame(color_frame, self.plan.width, self.plan.height)
        cur = self._intrinsics
        if dev is None or cur is None or self._file_calibration is not None or self.intrinsics_file:
            return
        if abs(dev.fx - cur.fx) > 1e-3 * cur.fx or abs(dev.cx - cur.cx) > 0.5 or abs(dev.cy - cur.cy) > 0.5:
            log.info("camera %s: using the frame's intrinsics %s (calibration gave %s)", self.device_id,
                     dev.to_dict(), cur.to_dict())
            self._intrinsics = dev


__all__ = ["DeviceSession", "IntrinsicsUnknownError", "OakDCamera", "OakDSession", "available_serials"]
