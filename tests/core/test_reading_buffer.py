"""ReadingBuffer: fresh reads, timeouts, staleness, publishing from worker threads; DeviceBase lifecycle."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from nbs_edge.hal import DeviceTimeoutError, NotConnectedError, StaleReadingError
from nbs_edge.hal.base import DeviceBase, ReadingBuffer, close_all


def test_wait_fresh_returns_only_new_readings():
    async def scenario():
        buf: ReadingBuffer[int] = ReadingBuffer("d")
        buf.bind(asyncio.get_running_loop())
        buf.publish(1)
        assert await buf.wait_fresh(1.0) == 1
        with pytest.raises(DeviceTimeoutError, match="no fresh reading"):
            await buf.wait_fresh(0.05)  # 1 was already returned
        asyncio.get_running_loop().call_later(0.02, buf.publish, 2)
        assert await buf.wait_fresh(1.0) == 2

    asyncio.run(scenario())


def test_publish_from_thread_wakes_waiter():
    async def scenario():
        buf: ReadingBuffer[int] = ReadingBuffer("d")
        buf.bind(asyncio.get_running_loop())
        t = threading.Thread(target=lambda: (time.sleep(0.05), buf.publish(7)))
        t.start()
        got = await buf.wait_fresh(2.0)
        t.join()
        return got

    assert asyncio.run(scenario()) == 7


def test_latest_staleness():
    async def scenario():
        buf: ReadingBuffer[str] = ReadingBuffer("cam")
        buf.bind(asyncio.get_running_loop())
        with pytest.raises(StaleReadingError, match="no reading yet"):
            buf.latest(1.0)
        buf.publish("a")
        assert buf.latest(1.0) == "a"
        await asyncio.sleep(0.03)
        with pytest.raises(StaleReadingError, match="old"):
            buf.latest(0.01)

    asyncio.run(scenario())


class Counting(DeviceBase):
    kind = "test device"

    def __init__(self, name: str, fail_close: bool = False) -> None:
        super().__init__(name)
        self.opened = 0
        self.closed = 0
        self.fail_close = fail_close

    async def _open(self) -> None:
        self.opened += 1

    async def _close(self) -> None:
        self.closed += 1
        if self.fail_close:
            raise RuntimeError(f"{self.device_id} failed to close")

    def guarded(self) -> None:
        self._require_connected()


def test_lifecycle_is_idempotent():
    async def scenario():
        d = Counting("d")
        with pytest.raises(NotConnectedError, match="'d' is not connected"):
            d.guarded()
        async with d:
            await d.connect()
            d.guarded()
        await d.close()
        assert (d.opened, d.closed) == (1, 1)

    asyncio.run(scenario())


def test_close_all_closes_every_device_and_reraises_first_failure():
    async def scenario():
        devs = [Counting("a", fail_close=True), Counting("b"), Counting("c", fail_close=True)]
        for d in devs:
            await d.connect()
        with pytest.raises(RuntimeError, match="a failed"):
            await close_all(devs)
        assert [d.closed for d in devs] == [1, 1, 1]

    asyncio.run(scenario())
