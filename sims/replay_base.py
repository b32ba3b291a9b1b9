"""Shared machinery of the MCAP replay twins: lifecycle, pacing, link faults, restamping."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from nbs_edge.errors import ConfigError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.readings import Provenance
from nbs_edge.sims.replay_session import ReplayOptions, ReplaySession

R = TypeVar("R")


def replay_path(section: Any, name: str) -> Path:
    if not section.replay_file:
        raise ConfigError(f"{name}.replay_file: required for the mcap_replay backend")
    path = Path(section.replay_file)
    if not path.is_file():
        raise ConfigError(f"{name}.replay_file: {path} not found")
    return path


class ReplayDevice(DeviceBase, Generic[R]):
    """Lifecycle, link faults and restamping shared by the replay twins."""

    def __init__(self, session: ReplaySession, device_id: str, options: ReplayOptions) -> None:
        super().__init__(device_id)
        self._session = session
        self._opts = options
        self._buffer: ReadingBuffer[R] = ReadingBuffer(device_id)
        self._seq = 0
        self._connected_at = 0.0
        self._task: asyncio.Task[None] | None = None
        self._failure: BaseException | None = None

    @property
    def options(self) -> ReplayOptions:
        return self._opts

    async def _open(self) -> None:
        self._session.acquire()
        self._buffer = ReadingBuffer(self.device_id)
        self._buffer.bind(asyncio.get_running_loop())
        self._connected_at = time.monotonic()
        self._on_open()
        self._failure: BaseException | None = None
        if not self._opts.as_fast_as_possible:
            self._task = asyncio.create_task(self._run_guarded(), name=f"replay:{self.device_id}")

    async def _run_guarded(self) -> None:
        try:
            await self._run_paced()
        except Exception as exc:  # noqa: BLE001 - surfaced by the next read()
            self._failure = exc

    def _check_failure(self) -> None:
        if self._failure is not None:
            raise DeviceOperationError(f"{self.kind} '{self.device_id}': replay failed: {self._failure}") \
                from self._failure

    def _on_open(self) -> None:
        pass

    async def _close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):  # closing anyway
                await self._task
            self._task = None
        self._session.release()

    async def _run_paced(self) -> None:  # pragma: no cover - overridden
        pass

    def _elapsed(self) -> float:
        return time.monotonic() - self._connected_at

    def link_lost(self) -> bool:
        """Whether the injected disconnect has happened."""
        t = self._opts.disconnect_after_s
        return self._connected and t is not None and self._elapsed() >= t

    def _check_link(self) -> None:
        self._require_connected()
        self._check_failure()
        if self.link_lost():
            raise DeviceOperationError(f"{self.kind} '{self.device_id}': link lost (replay disconnect injected "
                                       f"after {self._opts.disconnect_after_s} s)")

    def _provenance(self, t_recorded_ns: int) -> Provenance:
        self._seq += 1
        return Provenance(self.device_id, self._seq, time.monotonic_ns(), t_recorded_ns)

    async def _wait_fresh(self, timeout: float) -> R:
        """buffer.wait_fresh, cut short when the replay fails or the injected disconnect happens."""
        task = self._task
        if task is None or task.done():
            t = self._opts.disconnect_after_s
            limit = timeout if t is None else min(timeout, max(0.0, t - self._elapsed()))
            try:
                return await self._buffer.wait_fresh(limit)
            except DeviceTimeoutError:
                self._check_link()
                raise
        waiter = asyncio.ensure_future(self._buffer.wait_fresh(timeout))
        done, _ = await asyncio.wait({waiter, task}, return_when=asyncio.FIRST_COMPLETED)
        if waiter not in done:  # the paced task ended: failure, injected disconnect or end of recording
            try:
                self._check_link()
            except BaseException:
                waiter.cancel()
                with contextlib.suppress(asyncio.CancelledError, DeviceTimeoutError):
                    await waiter
                raise
        return await waiter

    def latest(self, max_age: float) -> R:
        self._check_link()
        return self._buffer.latest(max_age)

    async def _load(self, fn: Any, *args: Any) -> Any:
        def locked() -> Any:
            with self._session.lock:
                return fn(*args)

        return await asyncio.to_thread(locked)


class StreamReplay(ReplayDevice[R]):
    """A device replaying one recorded stream (log times ``self._times``)."""

    _times: list[int]

    def __init__(self, session: ReplaySession, device_id: str, options: ReplayOptions) -> None:
        super().__init__(session, device_id, options)
        self._next = 0  # next index of the timeline (fast mode)
        self._delivered = 0  # readings considered for delivery (drop counting)
        self._cache: tuple[int, R] | None = None

    def _on_open(self) -> None:
        self._next = 0
        self._delivered = 0

    def _read_recorded(self, t_ns: int) -> R:  # pragma: no cover - overridden
        raise NotImplementedError

    def _posed_time(self) -> int | None:
        """Recorded time of the reading to serve while the arm holds a pose (None: follow the stream)."""
        return None

    async def _recorded(self, t_ns: int) -> R:
        if self._cache is None or self._cache[0] != t_ns:
            self._cache = (t_ns, await self._load(self._read_recorded, t_ns))
        return self._cache[1]

    async def _publish(self, t_ns: int) -> None:
        reading = await self._recorded(t_ns)
        self._buffer.publish(dataclasses.replace(reading, provenance=self._provenance(t_ns)))  # type: ignore[type-var]

    def _take_drop(self) -> bool:
        dropped = self._opts.dropped(self._delivered)
        self._delivered += 1
        return dropped

    def _advance(self) -> int | None:
        """Next recorded time to deliver in fast mode, after drops; None at the end (no loop)."""
        while True:
            posed = self._posed_time()
            if posed is not None:
                t = posed
            else:
                if self._next >= len(self._times):
                    if not self._opts.loop:
                        return None
                    self._next = 0
                t = self._times[self._next]
                self._next += 1
            if not self._take_drop():
                return t

    async def read(self, timeout: float) -> R:
        """The next reading (fast mode: the next recorded one, delivered now)."""
        self._check_link()
        if self._opts.as_fast_as_possible:
            t = self._advance()
            if t is None:
                raise DeviceTimeoutError(f"{self.kind} '{self.device_id}': end of recording "
                                         f"{self._session.path} (loop disabled)")
            if self._opts.latency_s:
                await asyncio.sleep(min(self._opts.latency_s, timeout))
                if self._opts.latency_s > timeout:
                    raise DeviceTimeoutError(f"{self.device_id}: no fresh reading within {timeout:.3f} s")
            await self._publish(t)
        return await self._wait_fresh(timeout)

    def _posed_period_s(self) -> float:
        return 1.0 / 30.0

    async def _run_paced(self) -> None:
        times, speed, lat = self._times, self._opts.speed, self._opts.latency_s
        gap = float(np.median(np.diff(times))) if len(times) > 1 else 1e8
        due = time.monotonic()
        while True:
            start_clock, start_rec = due, times[0]
            for t in times:
                posed = self._posed_time()
                if posed is not None:  # held pose: the frame at it, at the camera rate
                    due = max(due, time.monotonic() - self._posed_period_s()) + self._posed_period_s()
                    t = posed
                else:
                    due = start_clock + (t - start_rec) * 1e-9 / speed
                await asyncio.sleep(max(0.0, due + lat - time.monotonic()))
                if self.link_lost():
                    return
                if not self._take_drop():
                    await self._publish(t)
            if not self._opts.loop and self._posed_time() is None:
                return
            due += gap * 1e-9 / speed


