"""SimCamera: a live-rendering RGB-D twin at the arm's current camera pose.

While connected it streams at ``camera.fps``: each frame is rendered at the true camera pose
(T_base_tcp @ hand_eye.T_tcp_camera; the exact render is reused while the arm stands still),
passed through the RGB-D sensor model, and published with the *reported* (noisy) pose.
Ground truth for frame ``seq`` (exact colour/depth/instances/object mask and the true pose):
:meth:`SimCamera.ground_truth` (the last ``GT_HISTORY`` frames are kept).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import OrderedDict
from typing import Any

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.sims.world import SimView, SimWorld

GT_HISTORY = 64  # ~2 s at 30 fps; frames share one exact render while the arm stands still


class SimCamera(DeviceBase):
    kind = "camera"

    def __init__(self, world: SimWorld, device_id: str = "camera0", fps: float = 30.0) -> None:
        super().__init__(device_id)
        self.world = world
        self.fps = fps
        self._buffer: ReadingBuffer[RgbdFrame] = ReadingBuffer(device_id)
        self._task: asyncio.Task[None] | None = None
        self._seq = 0
        self._views: OrderedDict[int, SimView] = OrderedDict()

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimCamera:
        return cls(SimWorld.shared(cfg, context), cfg.camera.id, cfg.camera.fps)

    @property
    def intrinsics(self) -> PinholeCamera:
        return self.world.camera

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._task = asyncio.create_task(self._stream(), name=f"sim-camera:{self.device_id}")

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
            view = await asyncio.to_thread(self.world.camera_view, self._seq, None, self.device_id)
            self._views[self._seq] = view
            while len(self._views) > GT_HISTORY:
                self._views.popitem(last=False)
            self._seq += 1
            self._buffer.publish(view.frame)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))

    async def read(self, timeout: float) -> RgbdFrame:
        """The next frame not returned before, within ``timeout`` s (DeviceTimeoutError otherwise)."""
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> RgbdFrame:
        self._require_connected()
        return self._buffer.latest(max_age)

    def ground_truth(self, seq: int | None = None) -> SimView:
        """The :class:`SimView` (frame + exact render + true pose + prior truth) of frame ``seq`` (default: newest)."""
        if not self._views:
            raise DataError(f"camera '{self.device_id}': no frame rendered yet")
        if seq is None:
            return next(reversed(self._views.values()))
        view = self._views.get(seq)
        if view is None:
            raise DataError(f"camera '{self.device_id}': ground truth of frame {seq} is gone "
                            f"(kept: {min(self._views)}..{max(self._views)})")
        return view
