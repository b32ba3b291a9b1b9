"""DenseTact optical tactile sensor: a fisheye USB camera looking at a hemispherical gel (V4L2).

Capture is MJPG 1024x768 at 30 fps with manual exposure, through
:class:`~nbs_edge.drivers.video_source.OpenCvFrameSource` (a stable ``/dev/v4l/by-id`` path, or a
video / image-sequence file as a stand-in). Each frame is cropped to ``crop_size`` square
(640x640) around the calibrated gel centre, pixels outside the gel circle are set to 0, and it is
delivered as a :class:`TactileFrame` (RGB) with the cropped fisheye model of the touch camera.

Per-sensor calibration file (JSON)::

    {"calibration_id": "dt-A17-2026-11-30",     # recorded with every frame
     "image_size": [1024, 768],                 # full sensor image (px)
     "center": [512.0, 384.0],                  # gel centre in the full image (px, pixel-edge origin)
     "radius": 300.0,                           # gel circle radius (px)
     "crop_size": 640,                          # square crop around the centre (px)
     "exposure": 156,                           # V4L2 exposure_time_absolute (100 us units)
     "fisheye": {"fx": 380.0, "fy": 380.0, "cx": 512.0, "cy": 384.0, "k": [0, 0, 0, 0]}}
"""

from __future__ import annotations

import asyncio
import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from nbs_edge.drivers.calibration_file import read_calibration_json
from nbs_edge.drivers.video_source import CaptureSettings, OpenCvFrameSource, list_v4l2_by_id
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.errors import (
    ConfigError,
    DataError,
    DeviceOperationError,
    NbsEdgeError,
)
from nbs_edge.hal.probe import ProbeResult
from nbs_edge.hal.readings import Provenance, TactileFrame

log = logging.getLogger(__name__)

SENSOR_SIZE = (1024, 768)
SENSOR_FPS = 30.0


# --------------------------------------------------------------------------- calibration


def _field(data: dict, key: str, source: str, kind: type | tuple[type, ...]) -> Any:
    if key not in data:
        raise DataError(f"{source}: missing field '{key}'")
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise DataError(f"{source}: field '{key}' has the wrong type ({type(value).__name__})")
    return value


def _numbers(data: dict, key: str, source: str, n: int) -> tuple[float, ...]:
    value = _field(data, key, source, list)
    if len(value) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise DataError(f"{source}: field '{key}' must be a list of {n} numbers, got {value!r}")
    if not np.all(np.isfinite(value)):
        raise DataError(f"{source}: field '{key}' has NaN or inf")
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class DenseTactCalibration:
    """Per-sensor constants: gel circle, crop window, exposure and the full-image fisheye model."""

    calibration_id: str
    image_width: int
    image_height: int
    center: tuple[float, float]
    radius: float
    crop_size: int
    exposure: float
    fisheye: FisheyeCamera

    @classmethod
    def from_dict(cls, data: Any, source: str = "<calibration>") -> DenseTactCalibration:
        if not isinstance(data, dict):
            raise DataError(f"{source}: expected a JSON object, got {type(data).__name__}")
        cal_id = _field(data, "calibration_id", source, str)
        if not cal_id.strip():
            raise DataError(f"{source}: field 'calibration_id' is empty")
        w, h = (int(v) for v in _numbers(data, "image_size", source, 2))
        cx, cy = _numbers(data, "center", source, 2)
        radius = float(_field(data, "radius", source, (int, float)))
        crop = _field(data, "crop_size", source, int)
        exposure = float(_field(data, "exposure", source, (int, float)))
        fe = _field(data, "fisheye", source, dict)
        fe_src = f"{source}: fisheye"
        f = [float(_field(fe, k, fe_src, (int, float))) for k in ("fx", "fy", "cx", "cy")]
        k = _numbers(fe, "k", fe_src, 4)
        if (w, h) != SENSOR_SIZE:
            log.warning("%s: image_size %dx%d differs from the DenseTact's %dx%d", source, w, h, *SENSOR_SIZE)
        if w <= 0 or h <= 0:
            raise DataError(f"{source}: field 'image_size' must be positive, got {w}x{h}")
        if not (0 < crop <= min(w, h)):
            raise DataError(f"{source}: field 'crop_size' {crop} must be in 1..{min(w, h)} for a {w}x{h} image")
        if not (0 < radius <= crop / 2):
            raise DataError(f"{source}: field 'radius' {radius} must be in (0, crop_size/2 = {crop / 2}]")
        if exposure <= 0:
            raise DataError(f"{source}: field 'exposure' must be positive, got {exposure}")
        try:
            camera = FisheyeCamera(w, h, f[0], f[1], f[2], f[3], k)
        except DataError as exc:
            raise DataError(f"{fe_src}: {exc}") from None
        cal = cls(cal_id, w, h, (cx, cy), radius, crop, exposure, camera)
        x0, y0 = cal.crop_origin
        if x0 < 0 or y0 < 0 or x0 + crop > w or y0 + crop > h:
            raise DataError(f"{source}: field 'center' ({cx}, {cy}) puts the {crop}x{crop} crop at ({x0}, {y0}), "
                            f"outside the {w}x{h} image")
        return cal

    @classmethod
    def load(cls, path: str | Path) -> DenseTactCalibration:
        p, data = read_calibration_json(path, "DenseTact")
        return cls.from_dict(data, str(p))

    def to_dict(self) -> dict[str, Any]:
        fe = self.fisheye
        return {"calibration_id": self.calibration_id, "image_size": [self.image_width, self.image_height],
                "center": list(self.center), "radius": self.radius, "crop_size": self.crop_size,
                "exposure": self.exposure,
                "fisheye": {"fx": fe.fx, "fy": fe.fy, "cx": fe.cx, "cy": fe.cy, "k": list(fe.k)}}

    @property
    def crop_origin(self) -> tuple[int, int]:
        """Top-left pixel (x0, y0) of the crop window in the full image."""
        half = self.crop_size / 2
        return int(round(self.center[0] - half)), int(round(self.center[1] - half))

    def cropped_camera(self) -> FisheyeCamera:
        """The fisheye model of the cropped image (principal point shifted by the crop origin)."""
        x0, y0 = self.crop_origin
        fe = self.fisheye
        return FisheyeCamera(self.crop_size, self.crop_size, fe.fx, fe.fy, fe.cx - x0, fe.cy - y0, fe.k)

    def mask(self) -> np.ndarray:
        """Gel mask of the crop, bool (S, S): pixel centres within ``radius`` of the centre."""
        x0, y0 = self.crop_origin
        u = np.arange(self.crop_size) + 0.5
        du = u[None, :] - (self.center[0] - x0)
        dv = u[:, None] - (self.center[1] - y0)
        return du * du + dv * dv <= self.radius * self.radius


def crop_and_mask(image_bgr: np.ndarray, cal: DenseTactCalibration, mask: np.ndarray | None = None) -> np.ndarray:
    """Full BGR frame (H, W, 3) -> gel crop RGB uint8 (S, S, 3), zero outside the gel circle."""
    if image_bgr.shape[:2] != (cal.image_height, cal.image_width):
        raise DataError(f"DenseTact frame is {image_bgr.shape[1]}x{image_bgr.shape[0]}, calibration "
                        f"'{cal.calibration_id}' expects {cal.image_width}x{cal.image_height}")
    x0, y0 = cal.crop_origin
    s = cal.crop_size
    crop = cv2.cvtColor(image_bgr[y0:y0 + s, x0:x0 + s], cv2.COLOR_BGR2RGB)
    crop[~(cal.mask() if mask is None else mask)] = 0
    return crop


# --------------------------------------------------------------------------- device


class DenseTactSensor(DeviceBase):
    """HAL ``TactileSensor``: a worker thread captures, crops and masks; the loop never blocks."""

    kind = "tactile"

    def __init__(self, device_id: str, device_path: str, calibration: DenseTactCalibration, fps: float = SENSOR_FPS,
                 allow_index_path: bool = False, reopen_backoff_s: tuple[float, float] = (0.5, 5.0)) -> None:
        super().__init__(device_id)
        self.calibration = calibration
        settings = CaptureSettings(calibration.image_width, calibration.image_height, fps, "MJPG",
                                   calibration.exposure)
        self.source = OpenCvFrameSource(device_path, settings, allow_index_path=allow_index_path,
                                        field="tactile.device_path")
        self.camera = calibration.cropped_camera()
        self._mask = calibration.mask()
        self.reopen_backoff_s = reopen_backoff_s
        self._buffer: ReadingBuffer[TactileFrame] = ReadingBuffer(device_id)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self.last_error: NbsEdgeError | None = None
        self.reopens = 0

    @classmethod
    def from_config(cls, cfg: Any, context: dict[str, Any]) -> DenseTactSensor:
        t = cfg.tactile
        if not t.device_path:
            raise ConfigError("tactile.device_path: required for densetact (a /dev/v4l/by-id/... path)")
        if not t.calibration_file:
            raise ConfigError("tactile.calibration_file: required for densetact (per-sensor JSON)")
        return cls(t.id, t.device_path, DenseTactCalibration.load(t.calibration_file), t.fps, t.allow_index_path)

    @classmethod
    def probe(cls) -> ProbeResult:
        """OpenCV with V4L2; stable USB video paths present (a DenseTact is one of them)."""
        if not hasattr(cv2, "CAP_V4L2"):
            return ProbeResult(False, "OpenCV was built without V4L2")
        paths = list_v4l2_by_id()
        return ProbeResult(True, "" if paths else "no /dev/v4l/by-id video devices", paths)

    async def read(self, timeout: float) -> TactileFrame:
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> TactileFrame:
        self._require_connected()
        return self._buffer.latest(max_age)

    # ------------------------------------------------------------------ lifecycle

    def _open_and_grab(self) -> TactileFrame:
        self.source.open()
        try:
            return self._grab()
        except BaseException:
            self.source.close()
            raise

    def _grab(self) -> TactileFrame:
        frame, t_device_ns = self.source.read()
        image = crop_and_mask(frame, self.calibration, self._mask)
        self._seq += 1
        return TactileFrame(image, self.calibration.calibration_id,
                            Provenance.now(self.device_id, self._seq, t_device_ns), self.camera)

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        first = await asyncio.to_thread(self._open_and_grab)  # bad path / size errors surface here
        self._buffer.publish(first)
        self._stop.clear()
        self._thread = threading.Thread(target=self._capture_loop, name=f"{self.device_id}-capture", daemon=True)
        self._thread.start()

    async def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 3.0)
            self._thread = None
        self.source.close()

    def _capture_loop(self) -> None:
        delay = self.reopen_backoff_s[0]
        while not self._stop.is_set():
            try:
                self._buffer.publish(self._grab())
                delay = self.reopen_backoff_s[0]
                continue
            except NbsEdgeError as exc:
                self.last_error = exc
            except Exception as exc:  # noqa: BLE001 - OpenCV errors become typed state, never escape
                self.last_error = DeviceOperationError(f"tactile '{self.device_id}': {type(exc).__name__}: {exc}")
            log.warning("tactile %s: %s; reopening in %.1f s", self.device_id, self.last_error, delay)
            self.source.close()
            if self._stop.wait(delay):
                return
            delay = min(delay * 2, self.reopen_backoff_s[1])
            try:
                self.source.open()
                self.reopens += 1
            except NbsEdgeError as exc:
                self.last_error = exc
            except Exception as exc:  # noqa: BLE001
                self.last_error = DeviceOperationError(f"tactile '{self.device_id}': reopen failed: {exc}")


__all__ = ["DenseTactCalibration", "DenseTactSensor", "crop_and_mask"]
