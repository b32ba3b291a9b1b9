"""SimTactile: a DenseTact-like twin on the arm (gel pose T_base_tcp @ sim.tactile.T_tcp_sensor).

Streams :class:`TactileFrame` images at ``sim.tactile.fps``; the matching radial depth, contact
mask and contact points (ground truth for the touch issue) come from :meth:`SimTactile.ground_truth`.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import OrderedDict
from typing import Any

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.sims.sensors import TactileReading
from nbs_edge.sims.world import SimWorld

CALIBRATION_ID = "sim-densetact"
GT_HISTORY = 32


class SimTactile(DeviceBase):
    kind = "tactile"

    def __init__(self, world: SimWorld, device_id: str = "tactile0", fps: float = 30.0) -> None:
        super().__init__(device_id)
        self.world = world
        self.fps = fps
        self._buffer: ReadingBuffer[TactileFrame] = ReadingBuffer(device_id)
        self._task: asyncio.Task[None] | None = None
        self._seq = 0
        self._readings: OrderedDict[int, TactileReading] = OrderedDict()

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimTactile:
        return cls(SimWorld.shared(cfg, context), cfg.tactile.id, cfg.sim.tactile.fps)

    @property
    def camera(self) -> FisheyeCamera:
        return self.world.tactile.camera

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._task = asyncio.create_task(self._stream(), name=f"sim-tactile:{self.device_id}")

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
            reading = await asyncio.to_thread(self.world.touch)
            self._readings[self._seq] = reading
            while len(self._readings) > GT_HISTORY:
                self._readings.popitem(last=False)
            frame = TactileFrame(reading.image, CALIBRATION_ID, Provenance.now(self.device_id, self._seq),
                                 reading.camera, reading.T_base_sensor.copy())
            self._seq += 1
            self._buffer.publish(frame)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))

    async def read(self, timeout: float) -> TactileFrame:
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> TactileFrame:
        self._require_connected()
        return self._buffer.latest(max_age)

    def ground_truth(self, seq: int | None = None) -> TactileReading:
        """Radial gel depth [H, W] (m), contact mask and contact points of frame ``seq`` (default: newest)."""
        if not self._readings:
            raise DataError(f"tactile '{self.device_id}': no reading yet")
        if seq is None:
            return next(reversed(self._readings.values()))
        reading = self._readings.get(seq)
        if reading is None:
            raise DataError(f"tactile '{self.device_id}': ground truth of frame {seq} is gone "
                            f"(kept: {min(self._readings)}..{max(self._readings)})")
        return reading
