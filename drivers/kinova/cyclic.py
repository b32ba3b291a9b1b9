"""BaseCyclic over UDP (port 10001): its own session, RefreshFeedback at a fixed rate, missed deadlines,
and a lost session re-opened.

One Frame per datagram. Each cycle sends a RefreshFeedback request; the reply must arrive before
the next cycle starts, otherwise the cycle counts as a missed deadline (late replies are dropped).
Cycles the loop slept through also count as missed.

The controller closes a UDP session that timed out; it then answers every request with
INVALID_SESSION. So does a controller that restarted. On such a reply, or when no feedback came for
``silence_reopen_s``, the loop stops sending, re-opens the session (CreateSession, each attempt waiting
``reopen_attempt_timeout_s``, back-off doubling from ``reopen_backoff_s``) for up to ``reopen_budget_s``,
and resumes. INVALID_SESSION replies to requests sent before the current session opened are ignored. Each step is reported to the
``on_event`` callbacks as a :class:`CyclicEvent` (``session_lost``, ``session_reopened``,
``session_failed``); on failure ``failure`` holds a :class:`CyclicSessionLost` and the loop stops:
the owner must stop the arm and fail. The credentials needed for that are kept in memory by the
channel only, never logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from nbs_edge.drivers.kinova.codec import (
    MAX_UDP_FRAME,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexProtocolError,
    SubError,
    decode_frame,
    encode_frame,
    parse_message,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import DeviceOperationError, DeviceTimeoutError, DeviceUnavailableError

log = logging.getLogger("nbs_edge.drivers.kinova")


class CyclicSessionLost(DeviceOperationError):
    """The UDP cyclic session was lost and could not be re-opened: no more feedback. Stop the arm."""


@dataclass(frozen=True)
class CyclicEvent:
    """What happened to the cyclic session: ``session_lost``, ``session_reopened`` or ``session_failed``."""

    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    error: CyclicSessionLost | None = None


@dataclass
class CyclicStats:
    sent: int = 0
    skipped: int = 0  # cycles the loop slept through (no request sent; counted as missed)
    received: int = 0
    missed_deadlines: int = 0
    late_replies: int = 0
    bad_datagrams: int = 0
    invalid_session_replies: int = 0
    session_losses: int = 0
    reopens: int = 0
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

    def __init__(self, host: str, port: int, device_id: int = 0, *, reopen_budget_s: float = 5.0,
                 reopen_backoff_s: float = 0.05, reopen_backoff_max_s: float = 1.0,
                 silence_reopen_s: float = 1.0, reopen_attempt_timeout_s: float = 0.2) -> None:
        self.host, self.port, self.device_id = host, port, device_id
        self.where = f"kortex {host}:{port}/udp"
        self.reopen_budget_s = reopen_budget_s
        self.reopen_backoff_s = reopen_backoff_s
        self.reopen_backoff_max_s = reopen_backoff_max_s
        self.silence_reopen_s = silence_reopen_s
        self.reopen_attempt_timeout_s = reopen_attempt_timeout_s
        self.failure: CyclicSessionLost | None = None
        self.session_id = 0
        self._login: Callable[[], pb.CreateSessionInfo] | None = None
        self._session_lost: str | None = None  # why the session is gone (set by the receive path)
        self._epoch_mid = 0  # message id of the CreateSession that opened the current session
        self._event_callbacks: list[Callable[[CyclicEvent], None]] = []
        self._msg_id = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._cyclic_id: int | None = None
        self._on_feedback: Callable[[pb.Feedback], None] | None = None
        self._task: asyncio.Task | None = None
        self._last_feedback = time.monotonic()
        self.stats = CyclicStats()

    async def open(self, username: str, password: str, session_ms: int, connection_ms: int,
                   timeout: float = 1.0) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self),
                                                                      remote_addr=(self.host, self.port))
        except OSError as exc:
            raise DeviceUnavailableError(f"{self.where}: {exc}") from exc
        def login() -> pb.CreateSessionInfo:  # the credentials live in this closure only
            return pb.CreateSessionInfo(username=username, password=password, session_inactivity_timeout=session_ms,
                                        connection_inactivity_timeout=connection_ms)

        self._login = login
        await self._create_session(timeout)

    async def _create_session(self, timeout: float, attempts: int = 3) -> None:
        """CreateSession on this channel (a fresh session id); DeviceUnavailableError if refused."""
        assert self._login is not None
        payload = self._login().SerializeToString()
        self.session_id = 0
        for _attempt in range(attempts):  # datagrams may be lost
            with contextlib.suppress(DeviceTimeoutError):
                frame = await self.request(UID.CreateSession, payload, timeout)
                if frame.header.error_code or frame.header.sub_error_code:
                    err = parse_message(pb.Error, frame.payload)
                    raise DeviceUnavailableError(
                        f"{self.where}: CreateSession refused "
                        f"(error {frame.header.error_code}+{frame.header.sub_error_code}: {err.error_sub_string})")
                self.session_id = frame.header.session_id or self.session_id
                self._epoch_mid = frame.header.message_id  # replies to requests before this are stale
                return
        raise DeviceTimeoutError(f"{self.where}: no CreateSession reply")

    def on_event(self, callback: Callable[[CyclicEvent], None]) -> None:
        """``callback(event)`` on the channel's loop for every session loss, re-open and failure."""
        self._event_callbacks.append(callback)

    def _emit(self, event: CyclicEvent) -> None:
        (log.error if event.kind == "session_failed" else log.warning)("%s", event.message)
        for cb in self._event_callbacks:
            try:
                cb(event)
            except Exception:  # noqa: BLE001 - a consumer bug must not stop the loop
                log.exception("kortex cyclic event callback failed")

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
        if h.sub_error_code == SubError.INVALID_SESSION and (
                h.message_id == self._cyclic_id or h.message_id not in self._pending):
            self.stats.invalid_session_replies += 1
            if not 0 < (h.message_id - self._epoch_mid) & 0xFFFF < 0x8000:
                return  # about a request sent before the current session was opened
            if self._cyclic_id is not None and h.message_id == self._cyclic_id:
                self._cyclic_id = None
            if self._task is not None and self._session_lost is None:
                self._session_lost = "the controller answered INVALID_SESSION"
            return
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
            self._last_feedback = time.monotonic()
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
        self.failure = None
        self._session_lost = None
        self._task = asyncio.ensure_future(self._cyclic_loop(1.0 / rate_hz))

    async def _cyclic_loop(self, period: float) -> None:
        t0 = self._last_feedback = time.monotonic()
        k = 0
        while True:
            now = time.monotonic()
            if self._session_lost is None and now - self._last_feedback > self.silence_reopen_s:
                self._session_lost = f"no feedback for {now - self._last_feedback:.2f} s"
            if self._session_lost is not None:
                if not await self._reopen():
                    return
                t0 = self._last_feedback = time.monotonic()
                k = 0
                continue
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

    async def _reopen(self) -> bool:
        """Re-open the lost session with back-off; False (``failure`` set, event sent) if it cannot."""
        reason, t_lost = self._session_lost, time.monotonic()
        self._cyclic_id = None
        self.stats.session_losses += 1
        self._emit(CyclicEvent("session_lost", f"{self.where}: cyclic session {self.session_id} lost ({reason}); "
                               "re-opening it", {"session_id": self.session_id, "reason": reason}))
        delay, attempt, last = self.reopen_backoff_s, 0, ""
        deadline = t_lost + self.reopen_budget_s
        while True:
            attempt += 1
            self._session_lost = None
            try:
                timeout = max(0.02, min(self.reopen_attempt_timeout_s, deadline - time.monotonic()))
                await self._create_session(timeout, attempts=1)
            except (DeviceTimeoutError, DeviceUnavailableError) as exc:
                last = str(exc)
            else:
                outage = time.monotonic() - t_lost
                self.stats.reopens += 1
                self._emit(CyclicEvent("session_reopened", f"{self.where}: cyclic session re-opened as "
                                       f"{self.session_id} after {outage:.2f} s ({attempt} attempt(s))",
                                       {"session_id": self.session_id, "attempts": attempt, "outage_s": outage}))
                return True
            if time.monotonic() + delay > deadline:
                break
            await asyncio.sleep(delay)
            delay = min(2 * delay, self.reopen_backoff_max_s)
        self.failure = CyclicSessionLost(
            f"{self.where}: cyclic session lost ({reason}) and not re-opened within {self.reopen_budget_s:.1f} s "
            f"({attempt} attempts; last: {last}); no arm feedback")
        self._emit(CyclicEvent("session_failed", str(self.failure), {"attempts": attempt, "reason": reason},
                               self.failure))
        self.stats.stopped = time.monotonic()
        self._task = None
        return False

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
