"""Shared plumbing of the live sim twins that stream: paced production in a worker thread, the
reading buffer (read/latest), and a bounded history of each reading's ground truth by sequence."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import OrderedDict
from typing import Generic, TypeVar

from nbs_edge.errors import DataError
from nbs_edge.hal.base import DeviceBase, ReadingBuffer

R = TypeVar("R")  # the published reading
G = TypeVar("G")  # its ground truth


class SimStreamDevice(DeviceBase, Generic[R, G]):
    """Subclasses implement ``_produce(seq) -> (reading, truth)`` (runs in a worker thread)."""

    history: int = 32
    no_truth_message: str = "no reading yet"

    def __init__(self, device_id: str, fps: float) -> None:
        super().__init__(device_id)
        self.fps = fps
        self._buffer: ReadingBuffer[R] = ReadingBuffer(device_id)
        self._task: asyncio.Task[None] | None = None
        self._seq = 0
        self._truth: OrderedDict[int, G] = OrderedDict()

    def _produce(self, seq: int) -> tuple[R, G]:  # pragma: no cover - overridden
        raise NotImplementedError

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._task = asyncio.create_task(self._stream(), name=f"sim-{self.kind}:{self.device_id}")

    async def _close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _stream(self) -> None:
        period = 1.0 / self.fps
        while True:
            t0 = time.monotonic()
            reading, truth = await asyncio.to_thread(self._produce, self._seq)
            self._truth[self._seq] = truth
            while len(self._truth) > self.history:
                self._truth.popitem(last=False)
            self._seq += 1
            self._buffer.publish(reading)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))

    async def read(self, timeout: float) -> R:
        """The next reading not returned before, within ``timeout`` s (DeviceTimeoutError otherwise)."""
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> R:
        self._require_connected()
        return self._buffer.latest(max_age)

    def ground_truth(self, seq: int | None = None) -> G:
        """Ground truth of reading ``seq`` (default: newest); the last ``history`` are kept."""
        if not self._truth:
            raise DataError(f"{self.kind} '{self.device_id}': {self.no_truth_message}")
        if seq is None:
            return next(reversed(self._truth.values()))
        truth = self._truth.get(seq)
        if truth is None:
            raise DataError(f"{self.kind} '{self.device_id}': ground truth of frame {seq} is gone "
                            f"(kept: {min(self._truth)}..{max(self._truth)})")
        return truth
