"""Shared plumbing for device backends: idempotent lifecycle, reading buffer with read/latest.

Backends subclass :class:`DeviceBase`, implement ``_open``/``_close`` and publish readings with
``self._buffer.publish(reading)``; ``read``/``latest`` then behave the same for every backend.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from nbs_edge.hal.errors import DeviceTimeoutError, NotConnectedError, StaleReadingError

R = TypeVar("R")


class ReadingBuffer(Generic[R]):
    """Holds the newest reading; wakes waiters on publish. Safe to publish from any thread."""

    def __init__(self, device_id: str) -> None:
        self.device_id = device_id
        self._latest: R | None = None
        self._latest_t_ns = 0
        self._version = 0
        self._returned_version = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._cond: asyncio.Condition | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._cond = asyncio.Condition()

    def publish(self, reading: R) -> None:
        """Store a reading (call from the loop or, for worker threads, any thread)."""
        loop = self._loop
        if loop is not None and loop.is_running():
            try:
                running = asyncio.get_running_loop()
            except RuntimeError:
                running = None
            if running is not loop:
                loop.call_soon_threadsafe(self._publish_in_loop, reading)
                return
        self._publish_in_loop(reading)

    def _publish_in_loop(self, reading: R) -> None:
        self._latest = reading
        self._latest_t_ns = time.monotonic_ns()
        self._version += 1
        if self._cond is not None:
            asyncio.ensure_future(self._notify())

    async def _notify(self) -> None:
        assert self._cond is not None
        async with self._cond:
            self._cond.notify_all()

    async def wait_fresh(self, timeout: float) -> R:
        """The next reading not yet returned by this method, within ``timeout`` seconds."""
        if self._cond is None:
            self.bind(asyncio.get_running_loop())
        assert self._cond is not None
        start_version = self._returned_version

        def fresh() -> bool:
            return self._version > start_version

        try:
            async with self._cond:
                await asyncio.wait_for(self._cond.wait_for(fresh), timeout)
        except TimeoutError as exc:
            raise DeviceTimeoutError(f"{self.device_id}: no fresh reading within {timeout:.3f} s") from exc
        self._returned_version = self._version
        assert self._latest is not None
        return self._latest

    def latest(self, max_age: float) -> R:
        """The newest reading if it arrived less than ``max_age`` seconds ago; never blocks."""
        if self._latest is None:
            raise StaleReadingError(f"{self.device_id}: no reading yet")
        age = (time.monotonic_ns() - self._latest_t_ns) * 1e-9
        if age > max_age:
            raise StaleReadingError(f"{self.device_id}: latest reading is {age:.3f} s old (max {max_age:.3f} s)")
        return self._latest


NoticeSink = Callable[[str, str, dict[str, Any]], None]  # (kind, message, data)


class DeviceBase:
    """Idempotent connect/close and async context manager; subclasses implement _open/_close.

    A device tells its owner what happened on its own (a lost link re-opened, feedback lost) through
    ``set_notice_sink``; the supervisor records those notices as ``/events``.
    """

    kind: str = "device"

    def __init__(self, device_id: str) -> None:
        self.device_id = device_id
        self._connected = False
        self._lock: asyncio.Lock | None = None
        self._notice_sink: NoticeSink | None = None

    def set_notice_sink(self, sink: NoticeSink | None) -> None:
        """Where ``_notice`` goes (called from any thread: the sink must be thread-safe)."""
        self._notice_sink = sink

    def _notice(self, kind: str, message: str, data: dict[str, Any] | None = None) -> None:
        sink = self._notice_sink
        if sink is not None:
            try:
                sink(kind, message, dict(data or {}))
            except Exception:  # noqa: BLE001 - telling must never break the device
                logging.getLogger("nbs_edge.hal").exception("notice sink failed for %s", kind)

    @property
    def connected(self) -> bool:
        return self._connected

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnectedError(f"{self.kind} '{self.device_id}' is not connected")

    async def _open(self) -> None:  # pragma: no cover - overridden
        pass

    async def _close(self) -> None:  # pragma: no cover - overridden
        pass

    async def connect(self) -> None:
        if self._lock is None:
            self._lock = asyncio.Lock()
        async with self._lock:
            if self._connected:
                return
            await self._open()
            self._connected = True

    async def close(self) -> None:
        if self._lock is None:
            self._lock = asyncio.Lock()
        async with self._lock:
            if not self._connected:
                return
            self._connected = False
            await self._close()

    async def __aenter__(self) -> Any:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def close_all(devices: list[Any], arms_first: bool = True) -> None:
    """Close every device even if some fail; arms first; re-raise the first failure afterwards."""
    from nbs_edge.hal.interfaces import Arm

    ordered = sorted(devices, key=lambda d: 0 if (arms_first and isinstance(d, Arm)) else 1)
    first: BaseException | None = None
    for dev in ordered:
        try:
            if isinstance(dev, Arm) and dev.connected:
                await dev.stop()
        except Exception as exc:  # noqa: BLE001 - keep stopping the others
            first = first or exc
        try:
            await dev.close()
        except Exception as exc:  # noqa: BLE001
            first = first or exc
    if first is not None:
        raise first
