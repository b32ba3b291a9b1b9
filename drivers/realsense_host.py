"""A device-less RealSense session: librealsense's own software device, syncer and aligner.

``SoftwareRealSenseSession`` registers a colour and a depth sensor on ``rs.software_device``
with chosen intrinsics, depth units and extrinsics, feeds them frames from a generator at the
plan's rate, and pairs them with ``rs.syncer``; the driver then runs its real conversion
(``rs.align`` to colour, depth scale) on those framesets. ``inject_disconnect()`` makes the next
``get`` fail like a USB drop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nbs_edge.drivers.realsense import RealSensePlan, require_pyrealsense
from nbs_edge.geometry import PinholeCamera

FrameGenerator = Callable[[int], tuple[np.ndarray, np.ndarray]]  # i -> (rgb [H,W,3] uint8, depth [H,W] raw uint16)


def _rs_intrinsics(rs: Any, cam: PinholeCamera) -> Any:
    intr = rs.intrinsics()
    intr.width, intr.height = cam.width, cam.height
    intr.fx, intr.fy, intr.ppx, intr.ppy = cam.fx, cam.fy, cam.cx, cam.cy
    intr.model = rs.distortion.none if not cam.dist else rs.distortion.brown_conrady
    intr.coeffs = list((tuple(cam.dist) + (0.0,) * 5)[:5])
    return intr


def plane_scene(plan: RealSensePlan, depth_raw: int = 800) -> FrameGenerator:
    """Colour gradient over a fronto-parallel plane at ``depth_raw`` depth units."""
    u, v = np.meshgrid(np.arange(plan.width), np.arange(plan.height))

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = np.stack([(u * 4 + i) % 256, (v * 4) % 256, np.full_like(u, (16 * i) % 256)], -1).astype(np.uint8)
        return rgb, np.full((plan.height, plan.width), depth_raw, np.uint16)

    return frame


class SoftwareRealSenseSession:
    """Session over ``rs.software_device`` (same attributes as RealSenseSession)."""

    def __init__(self, plan: RealSensePlan, serial: str | None = None, generator: FrameGenerator | None = None,
                 color_camera: PinholeCamera | None = None, depth_camera: PinholeCamera | None = None,
                 depth_units: float = 0.001, depth_to_color_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        rs = require_pyrealsense()
        w, h = plan.width, plan.height
        self.plan = plan
        self.serial = serial or "SW-RS-0001"
        color_camera = color_camera or PinholeCamera.from_fov(w, h, 69.0)
        depth_camera = depth_camera or PinholeCamera.from_fov(w, h, 87.0)
        self._dev = rs.software_device()
        self._dev.register_info(rs.camera_info.serial_number, self.serial)
        self._depth_sensor = self._dev.add_sensor("Depth")
        self._color_sensor = self._dev.add_sensor("Color")
        self._depth_profile = self._depth_sensor.add_video_stream(
            self._stream(rs, rs.stream.depth, 0, depth_camera, 2, rs.format.z16))
        self._color_profile = self._color_sensor.add_video_stream(
            self._stream(rs, rs.stream.color, 1, color_camera, 3, rs.format.rgb8))
        self._depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
        ex = rs.extrinsics()
        ex.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ex.translation = list(depth_to_color_m)
        self._depth_profile.register_extrinsics_to(self._color_profile, ex)
        self._dev.create_matcher(rs.matchers.default)
        self._syncer = rs.syncer()
        self._depth_sensor.open(self._depth_profile)
        self._color_sensor.open(self._color_profile)
        self._depth_sensor.start(self._syncer)
        self._color_sensor.start(self._syncer)
        self.depth_scale = float(self._dev.first_depth_sensor().get_depth_scale())
        self.color_intrinsics = self._color_profile.as_video_stream_profile().get_intrinsics()
        self.align = rs.align(rs.stream.color)
        self._fail: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._feed, args=(generator or plane_scene(plan),),
                                        name="rs-software-feed", daemon=True)
        self._thread.start()

    def _stream(self, rs: Any, kind: Any, uid: int, cam: PinholeCamera, bpp: int, fmt: Any) -> Any:
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt = cam.width, cam.height, int(self.plan.fps), bpp, fmt
        s.intrinsics = _rs_intrinsics(rs, cam)
        return s

    def _push(self, rs: Any, sensor: Any, profile: Any, pixels: np.ndarray, bpp: int, t_ms: float, i: int) -> None:
        f = rs.software_video_frame()
        f.pixels = np.ascontiguousarray(pixels)
        f.bpp, f.stride = bpp, bpp * self.plan.width
        f.timestamp, f.domain, f.frame_number = t_ms, rs.timestamp_domain.hardware_clock, i
        f.profile = profile.as_video_stream_profile()
        sensor.on_video_frame(f)

    def _feed(self, generator: FrameGenerator) -> None:
        rs = require_pyrealsense()
        period = 1.0 / self.plan.fps
        next_t = time.monotonic()
        i = 0
        while not self._stop.is_set():
            rgb, depth_raw = generator(i)
            # librealsense's matcher only pairs software frames stamped near its own clock (epoch ms);
            # stamped on the monotonic clock the depth stream stops pairing after a few frames.
            t_ms = time.time() * 1000.0
            try:
                self._push(rs, self._depth_sensor, self._depth_profile, depth_raw, 2, t_ms, i)
                self._push(rs, self._color_sensor, self._color_profile, rgb, 3, t_ms, i)
            except Exception:  # noqa: BLE001 - sensors stopped under us: the session is closing
                return
            i += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def inject_disconnect(self, message: str = "Frame didn't arrive within 2000 (simulated USB drop)") -> None:
        self._fail = RuntimeError(message)

    def get(self, timeout_s: float) -> Any | None:
        if self._fail is not None:
            raise self._fail
        ok, frames = self._syncer.try_wait_for_frames(int(timeout_s * 1000))
        return frames if ok else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for sensor in (self._depth_sensor, self._color_sensor):
            sensor.stop()
            sensor.close()


__all__ = ["SoftwareRealSenseSession", "plane_scene"]
