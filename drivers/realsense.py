"""Intel RealSense RGB-D camera through pyrealsense2 (``pip install 'nbs-edge[realsense]'``).

Colour (rgb8) and depth (z16) at ``camera.width x camera.height`` and ``camera.fps``; depth is
aligned to colour by ``rs.align`` and scaled by the device's depth scale to float32 metres
(0 = none); intrinsics come from the colour stream profile, or, preferred, from
``camera.intrinsics_file`` (``nbs-edge calibrate intrinsics``; refused for another serial). pyrealsense2 needs the system libusb
(``libusb-1.0.so.0``): when it is missing the driver says so (DeviceUnavailableError), and a
missing package names the extra (MissingExtraError). Blocking SDK calls and reconnects are the
shared :class:`~nbs_edge.drivers.session_camera.SessionCamera` worker's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field

from nbs_edge.config import CameraConfig, Section, validate_options
from nbs_edge.drivers.calibration_file import camera_intrinsics_file, check_intrinsics_serial
from nbs_edge.drivers.session_camera import CameraSession, SessionCamera
from nbs_edge.errors import ConfigError, DataError, DeviceInitError, DeviceUnavailableError, MissingExtraError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.probe import ProbeResult

log = logging.getLogger(__name__)

LIBUSB_HINT = "install the system libusb (Debian/Ubuntu: apt-get install libusb-1.0-0)"


def require_pyrealsense() -> Any:
    """The pyrealsense2 module; MissingExtraError if absent, DeviceUnavailableError if libusb is missing."""
    try:
        import pyrealsense2 as rs
    except ModuleNotFoundError as exc:
        raise MissingExtraError("RealSense camera", "pyrealsense2", "realsense") from exc
    except ImportError as exc:
        if "libusb" in str(exc):
            raise DeviceUnavailableError(f"pyrealsense2 is installed but cannot load the system libusb ({exc}); "
                                         f"{LIBUSB_HINT}") from exc
        raise DeviceUnavailableError(f"pyrealsense2 failed to load: {exc}") from exc
    return rs


class RealSenseOptions(Section):
    """``camera.options`` of the realsense backend."""

    frame_timeout_s: float = Field(2.0, gt=0, description="no frameset for this long = link lost -> reconnect")
    reconnect_initial_s: float = Field(0.5, gt=0)
    reconnect_max_s: float = Field(8.0, gt=0)


@dataclass(frozen=True)
class RealSensePlan:
    width: int
    height: int
    fps: float
    options: RealSenseOptions


def plan_streams(cam: CameraConfig) -> RealSensePlan:
    opts = validate_options(RealSenseOptions, cam.options, "camera.options", "RealSense options")
    if int(cam.fps) != cam.fps:
        raise ConfigError(f"camera.fps: RealSense streams need an integer rate, got {cam.fps}")
    return RealSensePlan(cam.width, cam.height, cam.fps, opts)


def pinhole_from_rs(intr: Any) -> PinholeCamera:
    """``rs.intrinsics`` -> PinholeCamera (Brown-Conrady k1 k2 p1 p2 k3 kept; all-zero -> none)."""
    coeffs = tuple(float(c) for c in intr.coeffs)
    model = str(intr.model).rsplit(".", 1)[-1]
    dist: tuple[float, ...] = ()
    if any(coeffs):
        if model not in ("brown_conrady", "modified_brown_conrady", "inverse_brown_conrady"):
            raise DataError(f"RealSense colour intrinsics: unsupported distortion model {model}")
        if model != "brown_conrady":
            log.warning("RealSense %s distortion approximated by OpenCV's radial-tangential model", model)
        dist = coeffs[:5]
    return PinholeCamera(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.ppx),
                         float(intr.ppy), dist)


def frameset_to_arrays(frameset: Any, align: Any, depth_scale: float, width: int,
                       height: int) -> tuple[np.ndarray, np.ndarray, int | None] | None:
    """An rs.frameset -> (RGB uint8 [H,W,3], depth float32 m [H,W] aligned to colour, t_device_ns).

    None when the set lacks colour or depth (the syncer's partial sets).
    """
    aligned = align.process(frameset)
    color_f = aligned.get_color_frame()
    depth_f = aligned.get_depth_frame()
    if not color_f or not depth_f:
        return None
    color = np.array(color_f.get_data(), dtype=np.uint8, copy=True)
    raw = np.asanyarray(depth_f.get_data())
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(f"RealSense depth: expected z16 (uint16 HxW), got {raw.dtype} {raw.shape}")
    if color.shape != (height, width, 3):
        raise DataError(f"RealSense colour is {color.shape}, configured {width}x{height} rgb8")
    if raw.shape != (height, width):
        raise DataError(f"RealSense aligned depth is {raw.shape}, configured {width}x{height}")
    depth = raw.astype(np.float32) * np.float32(depth_scale)
    return color, depth, int(round(color_f.get_timestamp() * 1e6))


def connected_serials() -> list[str]:
    rs = require_pyrealsense()
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


class RealSenseSession:
    """A started rs.pipeline on one device, with its depth scale, colour intrinsics and aligner."""

    def __init__(self, plan: RealSensePlan, serial: str | None) -> None:
        rs = require_pyrealsense()
        serials = connected_serials()
        if serial and serial not in serials:
            raise DeviceUnavailableError(f"RealSense with serial '{serial}' not found (connected: "
                                         f"{', '.join(serials) or 'none'})")
        if not serials:
            raise DeviceUnavailableError("no RealSense device found (set camera.serial to choose one)")
        self.serial = serial or serials[0]
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, plan.width, plan.height, rs.format.rgb8, int(plan.fps))
        cfg.enable_stream(rs.stream.depth, plan.width, plan.height, rs.format.z16, int(plan.fps))
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as exc:
            raise DeviceInitError(f"RealSense '{self.serial}': cannot start {plan.width}x{plan.height} at "
                                  f"{plan.fps} fps: {exc}") from exc
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self.color_intrinsics = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.align = rs.align(rs.stream.color)

    def get(self, timeout_s: float) -> Any | None:
        ok, frames = self.pipeline.try_wait_for_frames(int(timeout_s * 1000))
        return frames if ok else None

    def close(self) -> None:
        self.pipeline.stop()


SessionFactory = Callable[[RealSensePlan, "str | None"], CameraSession]


class RealSenseCamera(SessionCamera):
    """HAL ``RgbdCamera`` for Intel RealSense D400-family cameras."""

    vendor = "RealSense"

    def __init__(self, device_id: str, plan: RealSensePlan, serial: str | None = None,
                 session_factory: SessionFactory | None = None, intrinsics_file: str | None = None) -> None:
        o = plan.options
        super().__init__(device_id, o.frame_timeout_s, (o.reconnect_initial_s, o.reconnect_max_s))
        self.plan = plan
        self.serial = serial
        self.intrinsics_file = intrinsics_file
        if intrinsics_file:
            check_intrinsics_serial(intrinsics_file, serial, f"RealSense '{device_id}'")
        self._factory: SessionFactory = session_factory or RealSenseSession
        self._align: Any = None
        self._depth_scale = 0.0

    @classmethod
    def from_config(cls, cfg: Any, context: dict[str, Any]) -> RealSenseCamera:
        cam = cfg.camera
        return cls(cam.id, plan_streams(cam), cam.serial, intrinsics_file=cam.intrinsics_file)

    @classmethod
    def probe(cls) -> ProbeResult:
        try:
            serials = connected_serials()
        except DeviceUnavailableError as exc:  # MissingExtraError included
            return ProbeResult(False, str(exc))
        except RuntimeError as exc:
            return ProbeResult(False, f"RealSense device query failed: {exc}")
        return ProbeResult(True, "" if serials else "no RealSense found", serials)

    def _open_session(self) -> Any:
        session = self._factory(self.plan, self.serial)
        try:
            cam = pinhole_from_rs(session.color_intrinsics)
            if cam.size != (self.plan.width, self.plan.height):
                raise DataError(f"RealSense '{session.serial}': colour profile is {cam.width}x{cam.height}, "
                                f"configured {self.plan.width}x{self.plan.height}")
            if not session.depth_scale > 0:
                raise DataError(f"RealSense '{session.serial}': invalid depth scale {session.depth_scale}")
            if self.intrinsics_file:
                cam = camera_intrinsics_file(self.intrinsics_file, session.serial, self.plan.width, self.plan.height,
                                             f"RealSense '{session.serial}'")
        except DataError:
            session.close()
            raise
        self.serial = self.serial or session.serial
        self._intrinsics = cam
        self._align = session.align
        self._depth_scale = session.depth_scale
        return session

    def _convert(self, frameset: Any) -> tuple[np.ndarray, np.ndarray, int | None] | None:
        return frameset_to_arrays(frameset, self._align, self._depth_scale, self.plan.width, self.plan.height)


__all__ = ["RealSenseCamera", "RealSenseOptions", "RealSensePlan", "RealSenseSession", "connected_serials",
           "frameset_to_arrays", "pinhole_from_rs", "plan_streams", "require_pyrealsense"]
