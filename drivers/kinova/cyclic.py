"""BaseCyclic over UDP (port 10001): its own session, RefreshFeedback at a fixed rate, missed deadlines.

One Frame per datagram. Each cycle sends a RefreshFeedback request; the reply must arrive before
the next cycle starts, otherwise the cycle counts as a missed deadline (late replies are dropped).
Cycles the loop slept through also count as missed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from nbs_edge.drivers.kinova.codec import (
    MAX_UDP_FRAME,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexProtocolError,
    decode_frame,
    encode_frame,
    parse_message,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import DeviceTimeoutError, DeviceUnavailableError

log = logging.getLogger("nbs_edge.drivers.kinova")


@dataclass
class CyclicStats:
    sent: int = 0
    skipped: int = 0  # cycles the loop slept through (no request sent; counted as missed)
    received: int = 0
    missed_deadlines: int = 0
    late_replies: int = 0
    bad_datagrams: int = 0
    started: float = field(default_factory=time.monotonic)
    stopped: float | None = None

    @property
    def rate_hz(self) -> float:
        """Feedback replies received per second since the loop started."""
        elapsed = (self.stopped or time.monotonic()) - self.started
        return self.received / elapsed if elapsed > 0 else 0.0


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, channel: UdpChannel) -> None:
        self.channel = channel

    def datagram_received(self, data: bytes, addr) -> None:
        self.channel._on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        log.debug("kortex udp: %s", exc)


class UdpChannel:
    """The UDP transport with its own session and message-id counter."""

    def __init__(self, host: str, port: int, device_id: int = 0) -> None:
        self.host, self.port, self.device_id = host, port, device_id
        self.session_id = 0
        self._msg_id = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._cyclic_id: int | None = None
        self._on_feedback: Callable[[pb.Feedback], None] | None = None
        self._task: asyncio.Task | None = None
        self.stats = CyclicStats()

    async def open(self, username: str, password: str, session_ms: int, connection_ms: int,
                   timeout: float = 1.0) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self),
                                                                      remote_addr=(self.host, self.port))
        except OSError as exc:
            raise DeviceUnavailableError(f"kortex {self.host}:{self.port}/udp: {exc}") from exc
        info = pb.CreateSessionInfo(username=username, password=password, session_inactivity_timeout=session_ms,
                                    connection_inactivity_timeout=connection_ms)
        for _attempt in range(3):  # datagrams may be lost
            with contextlib.suppress(DeviceTimeoutError):
                frame = await self.request(UID.CreateSession, info.SerializeToString(), timeout)
                if frame.header.error_code or frame.header.sub_error_code:
                    err = parse_message(pb.Error, frame.payload)
                    raise DeviceUnavailableError(
                        f"kortex {self.host}:{self.port}/udp: CreateSession refused "
                        f"(error {frame.header.error_code}+{frame.header.sub_error_code}: {err.error_sub_string})")
                return
        raise DeviceTimeoutError(f"kortex {self.host}:{self.port}/udp: no CreateSession reply")

    def _next_id(self) -> int:
        self._msg_id = (self._msg_id + 1) & 0xFFFF
        return self._msg_id

    def _send(self, uid: int, payload: bytes = b"") -> int:
        assert self._transport is not None
        mid = self._next_id()
        h = FrameHeader.for_uid(FrameType.REQUEST, uid, message_id=mid, session_id=self.session_id,
                                device_id=self.device_id)
        self._transport.sendto(encode_frame(KortexFrame(h, payload)))
        return mid

    async def request(self, uid: int, payload: bytes = b"", timeout: float = 1.0) -> KortexFrame:
        mid = self._send(uid, payload)
        fut = self._pending[mid] = asyncio.get_running_loop().create_future()
        try:
            return await asyncio.wait_for(fut, timeout)
        except TimeoutError as exc:
            raise DeviceTimeoutError(f"kortex udp: no reply to {uid:#x} within {timeout} s") from exc
        finally:
            self._pending.pop(mid, None)

    def _on_datagram(self, data: bytes) -> None:
        if len(data) > MAX_UDP_FRAME:
            self.stats.bad_datagrams += 1
            return
        try:
            frame = decode_frame(data)
        except KortexProtocolError as exc:
            self.stats.bad_datagrams += 1
            log.debug("kortex udp: %s", exc)
            return
        h = frame.header
        if h.frame_type != FrameType.RESPONSE:
            return
        if h.session_id:
            self.session_id = h.session_id
        if self._cyclic_id is not None and h.message_id == self._cyclic_id:
            self._cyclic_id = None
            if h.error_code or h.sub_error_code:
                self.stats.bad_datagrams += 1
                return
            try:
                fb = parse_message(pb.Feedback, frame.payload, h)
            except KortexProtocolError:
                self.stats.bad_datagrams += 1
                return
            self.stats.received += 1
            if self._on_feedback is not None:
                try:
                    self._on_feedback(fb)
                except Exception:  # noqa: BLE001 - a consumer bug must not stop the loop
                    log.exception("kortex cyclic feedback callback failed")
            return
        fut = self._pending.get(h.message_id)
        if fut is not None and not fut.done():
            fut.set_result(frame)
        else:
            self.stats.late_replies += 1

    # ------------------------------------------------------------------ cyclic loop

    def start_cyclic(self, rate_hz: float, on_feedback: Callable[[pb.Feedback], None]) -> None:
        if rate_hz <= 0:
            raise ValueError("cyclic rate must be positive")
        self.stop_cyclic()
        self._on_feedback = on_feedback
        self.stats = CyclicStats()
        self._task = asyncio.ensure_future(self._cyclic_loop(1.0 / rate_hz))

    async def _cyclic_loop(self, period: float) -> None:
        t0 = time.monotonic()
        k = 0
        while True:
            if self._cyclic_id is not None:  # the previous cycle's reply did not come in time
                self.stats.missed_deadlines += 1
            self._cyclic_id = self._send(UID.RefreshFeedback)
            self.stats.sent += 1
            k += 1
            now = time.monotonic()
            behind = int((now - (t0 + k * period)) / period)
            if behind > 0:  # slept through whole cycles: count them and skip ahead
                self.stats.missed_deadlines += behind
                self.stats.skipped += behind
                k += behind
            await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))

    def stop_cyclic(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
            self.stats.stopped = time.monotonic()
        self._cyclic_id = None

    async def close(self) -> None:
        self.stop_cyclic()
        if self._transport is not None:
            with contextlib.suppress(Exception):
                self._send(UID.CloseSession)
            self._transport.close()
            self._transport = None
