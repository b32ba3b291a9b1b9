"""Shared worker for SDK-backed RGB-D cameras (OAK-D, RealSense): sessions, reconnect, typed errors.

A *session* is one opened device stream: ``get(timeout_s)`` returns the SDK's next item (None on
timeout) and ``close()`` ends it. A worker thread owns every blocking SDK call; an exception
from ``get`` (a USB drop) or no item within ``frame_timeout_s`` closes the session and reopens it
with exponential back-off. Subclasses open sessions and turn items into arrays; vendor
exceptions become typed errors in ``last_error`` and never escape the thread.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from typing import Any, Protocol

import numpy as np

from nbs_edge.errors import (
    DataError,
    DeviceOperationError,
    DeviceTimeoutError,
    NbsEdgeError,
    NotConnectedError,
    ProtocolError,
)
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.interfaces import RgbdCamera
from nbs_edge.hal.readings import Provenance, RgbdFrame

log = logging.getLogger(__name__)


class IntrinsicsUnknownError(NotConnectedError, AttributeError):
    """Intrinsics come from the device calibration: connect first (or give camera.calibration_file)."""


class CameraSession(Protocol):
    serial: str

    def get(self, timeout_s: float) -> Any | None: ...

    def close(self) -> None: ...


def translate(device_id: str, what: str, exc: BaseException) -> NbsEdgeError:
    """A typed error for any exception met at the SDK boundary (typed ones pass through)."""
    if isinstance(exc, NbsEdgeError):
        return exc
    return DeviceOperationError(f"camera '{device_id}': {what}: {type(exc).__name__}: {exc}")


class SessionCamera(DeviceBase):
    """HAL ``RgbdCamera`` plumbing; subclasses implement ``_open_session`` and ``_convert``."""

    kind = "camera"
    vendor = "camera"

    def __init__(self, device_id: str, frame_timeout_s: float, reconnect_s: tuple[float, float]) -> None:
        super().__init__(device_id)
        self.frame_timeout_s = frame_timeout_s
        self.reconnect_s = reconnect_s
        self._intrinsics: PinholeCamera | None = None
        self._buffer: ReadingBuffer[RgbdFrame] = ReadingBuffer(device_id)
        self._session: CameraSession | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self.last_error: NbsEdgeError | None = None
        self.reconnects = 0
        self.dropped_bad = 0

    # ------------------------------------------------------------------ subclass hooks

    def _open_session(self) -> CameraSession:
        """Open the device (blocking, in a thread); set ``self._intrinsics``; raise typed errors."""
        raise NotImplementedError

    def _convert(self, item: Any) -> tuple[np.ndarray, np.ndarray, int | None] | None:
        """SDK item -> (RGB uint8 [H,W,3], depth float32 m [H,W], t_device_ns); None drops it."""
        raise NotImplementedError

    # ------------------------------------------------------------------ HAL

    @property
    def intrinsics(self) -> PinholeCamera:
        if self._intrinsics is None:
            raise IntrinsicsUnknownError(f"camera '{self.device_id}': intrinsics come from the device calibration; "
                                         f"connect first or set camera.calibration_file")
        return self._intrinsics

    async def read(self, timeout: float) -> RgbdFrame:
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> RgbdFrame:
        self._require_connected()
        return self._buffer.latest(max_age)

    # ------------------------------------------------------------------ lifecycle

    def _open_session_typed(self) -> CameraSession:
        try:
            return self._open_session()
        except (NbsEdgeError, RuntimeError, OSError) as exc:
            raise translate(self.device_id, f"cannot open {self.vendor}", exc) from exc

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._session = await asyncio.to_thread(self._open_session_typed)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.device_id}-{self.vendor}", daemon=True)
        self._thread.start()

    async def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, self.frame_timeout_s + 3.0)
            self._thread = None
        await asyncio.to_thread(self._close_session)

    def _close_session(self) -> None:
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # noqa: BLE001 - a dead device must not fail teardown
                log.warning("camera %s: closing the %s session failed: %s", self.device_id, self.vendor, exc)

    # ------------------------------------------------------------------ worker thread

    def _run(self) -> None:
        delay = self.reconnect_s[0]
        while not self._stop.is_set():
            if self._session is None:
                try:
                    self._session = self._open_session_typed()
                except NbsEdgeError as exc:
                    self.last_error = exc
                    log.warning("camera %s: reconnect failed: %s; retrying in %.1f s", self.device_id, exc, delay)
                    self._stop.wait(delay)
                    delay = min(delay * 2, self.reconnect_s[1])
                    continue
                self.reconnects += 1
                delay = self.reconnect_s[0]
                log.info("camera %s: %s reconnected (%d)", self.device_id, self.vendor, self.reconnects)
            try:
                item = self._session.get(self.frame_timeout_s)
                if item is None:
                    raise DeviceTimeoutError(f"no frames for {self.frame_timeout_s:.1f} s")
            except Exception as exc:  # noqa: BLE001 - USB/XLink errors end here: reconnect
                self.last_error = translate(self.device_id, f"{self.vendor} link lost", exc)
                log.error("%s; reconnecting", self.last_error)
                self._close_session()
                continue
            self._publish(item)

    def _publish(self, item: Any) -> None:
        try:
            converted = self._convert(item)
            if converted is None:
                return
            color, depth, t_device_ns = converted
            self._seq += 1
            frame = RgbdFrame(color, depth, self.intrinsics, Provenance.now(self.device_id, self._seq, t_device_ns))
        except (DataError, ProtocolError) as exc:
            self.dropped_bad += 1
            self.last_error = exc
            log.warning("camera %s: dropped a frame: %s", self.device_id, exc)
            return
        self._buffer.publish(frame)


# Before connect() the intrinsics are unknown (an AttributeError), which Python 3.11's structural
# isinstance() reads as "no such member"; declare the implementation explicitly instead.
RgbdCamera.register(SessionCamera)

__all__ = ["CameraSession", "IntrinsicsUnknownError", "SessionCamera", "translate"]
