"""A device-less OAK-D session: host frames through depthai's own Sync node on a host-only pipeline.

``HostSyncSession`` has the interface of the device session (``calibration``, ``get``, ``close``)
but its colour/depth ImgFrames are made on the host (from arrays, optionally by a generator at a
fixed rate) and paired by a real ``dai.node.Sync`` in ``dai.Pipeline(False)``. The driver code
path after the queue is the one used with hardware. ``inject_disconnect()`` makes the next
``get`` fail like an XLink error, to exercise the reconnect logic.
"""

from __future__ import annotations

import datetime
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nbs_edge.drivers.oakd_calibration import require_depthai
from nbs_edge.drivers.oakd_pipeline import OakDPlan, add_sync

FrameGenerator = Callable[[int], tuple[np.ndarray, np.ndarray]]  # i -> (rgb [H,W,3] uint8, depth [H,W] m)


def make_color_frame(rgb: np.ndarray, t_device_ns: int, seq: int, intrinsics: Any = None) -> Any:
    """An RGB888i ImgFrame from an RGB uint8 (H, W, 3) array, stamped on the device clock."""
    dai = require_depthai()
    f = dai.ImgFrame()
    f.setCvFrame(np.ascontiguousarray(rgb[..., ::-1]), dai.ImgFrame.Type.BGR888i)
    _stamp(f, t_device_ns, seq)
    if intrinsics is not None:
        f.setTransformation(dai.ImgTransformation(intrinsics.width, intrinsics.height, intrinsics.K.tolist()))
    return f


def make_depth_frame(depth_m: np.ndarray, t_device_ns: int, seq: int) -> Any:
    """A RAW16 (millimetre) ImgFrame from float metres (H, W), as StereoDepth.depth sends."""
    dai = require_depthai()
    mm = np.clip(np.round(np.asarray(depth_m, dtype=np.float64) * 1000.0), 0, 65535).astype(np.uint16)
    f = dai.ImgFrame()
    f.setFrame(mm)
    f.setType(dai.ImgFrame.Type.RAW16)
    f.setWidth(mm.shape[1])
    f.setHeight(mm.shape[0])
    _stamp(f, t_device_ns, seq)
    return f


def _stamp(f: Any, t_device_ns: int, seq: int) -> None:
    td = datetime.timedelta(microseconds=t_device_ns / 1000)
    f.setTimestampDevice(td)
    f.setTimestamp(td)
    f.setSequenceNum(seq)


def synthetic_scene(plan: OakDPlan) -> FrameGenerator:
    """A moving colour gradient over a tilted depth plane (0.4-0.8 m) with a hole of no readings."""
    h, w = plan.height, plan.width
    u, v = np.meshgrid(np.arange(w), np.arange(h))

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = np.stack([(u + 3 * i) % 256, (v * 2) % 256, np.full_like(u, (40 * i) % 256)], axis=-1).astype(np.uint8)
        depth = (0.4 + 0.4 * v / max(h - 1, 1)).astype(np.float32)
        depth[h // 3: h // 2, w // 3: w // 2] = 0.0
        return rgb, depth

    return frame


class HostSyncSession:
    """Host-only depthai pipeline with a Sync node; frames sent by the caller or a generator thread."""

    def __init__(self, plan: OakDPlan, calibration: Any, generator: FrameGenerator | None = None,
                 serial: str = "host-only", depth_lag_ns: int = 1_000_000) -> None:
        dai = require_depthai()
        self.plan = plan
        self.calibration = calibration
        self.serial = serial
        self.depth_lag_ns = depth_lag_ns
        self._pipeline = dai.Pipeline(False)
        sync = add_sync(self._pipeline, plan, on_host=True)
        self._rgb_in = sync.inputs["rgb"].createInputQueue()
        self._depth_in = sync.inputs["depth"].createInputQueue()
        self._out = sync.out.createOutputQueue(maxSize=plan.options.queue_size, blocking=False)
        self._pipeline.start()
        self._fail: BaseException | None = None
        self._stop = threading.Event()
        self._seq = 0
        self._t0_ns = time.monotonic_ns()
        self._thread: threading.Thread | None = None
        if generator is not None:
            self._thread = threading.Thread(target=self._feed, args=(generator,), name="oakd-host-feed", daemon=True)
            self._thread.start()

    def send(self, rgb: np.ndarray, depth_m: np.ndarray, t_device_ns: int | None = None,
             depth_lag_ns: int | None = None) -> int:
        """Queue one colour/depth pair; returns the colour frame's device time (ns)."""
        self._seq += 1
        t = t_device_ns if t_device_ns is not None else time.monotonic_ns() - self._t0_ns
        lag = self.depth_lag_ns if depth_lag_ns is None else depth_lag_ns
        self._rgb_in.send(make_color_frame(rgb, t, self._seq))
        self._depth_in.send(make_depth_frame(depth_m, t + lag, self._seq))
        return t

    def _feed(self, generator: FrameGenerator) -> None:
        period = 1.0 / self.plan.fps
        next_t = time.monotonic()
        i = 0
        while not self._stop.is_set():
            rgb, depth = generator(i)
            try:
                self.send(rgb, depth)
            except Exception:  # noqa: BLE001 - pipeline stopped under us: the session is closing
                return
            i += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def inject_disconnect(self, message: str = "Communication exception - X_LINK_ERROR (simulated)") -> None:
        self._fail = RuntimeError(message)

    def get(self, timeout_s: float) -> Any | None:
        if self._fail is not None:
            raise self._fail
        return self._out.get(datetime.timedelta(seconds=timeout_s))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._pipeline.stop()


def host_session_factory(calibration: Any, generator: FrameGenerator | None = None,
                         sessions: list[HostSyncSession] | None = None) -> Callable[[OakDPlan, str | None], Any]:
    """A session factory for OakDCamera that opens HostSyncSessions (kept in ``sessions`` if given)."""

    def open_session(plan: OakDPlan, serial: str | None) -> HostSyncSession:
        s = HostSyncSession(plan, calibration, generator or synthetic_scene(plan), serial=serial or "host-only")
        if sessions is not None:
            sessions.append(s)
        return s

    return open_session


__all__ = ["HostSyncSession", "host_session_factory", "make_color_frame", "make_depth_frame", "synthetic_scene"]
