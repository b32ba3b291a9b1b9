"""The contact monitor ends with its move even when a read swallows the cancellation (as Python 3.11's
asyncio.wait_for does when the read completes at the moment it is cancelled)."""

from __future__ import annotations

import asyncio

import numpy as np

from nbs_edge.config import TouchConfig, WorkspaceBox
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.touch.contact import ContactMeter
from nbs_edge.touch.guarded import GuardedTouch
from tests.touch.test_contact_meter import CAM, N, R


class FlatDepth:
    needs_reference = False

    def predict(self, frame, reference=None):
        return np.full((N, N), R, np.float32)


class SwallowingTactile:
    """Frames every 50 ms (a read spends far longer waiting than the monitor measuring, so the move ends during
    a read even on a loaded machine); every cancelled read returns a frame instead of ending (cancellation swallowed)."""

    device_id = "dt1"

    def __init__(self) -> None:
        self.seq = self.swallowed = 0

    async def read(self, timeout: float) -> TactileFrame:
        self.seq += 1
        frame = TactileFrame(np.zeros((N, N, 3), np.uint8), "c", Provenance.now("dt1", self.seq), CAM)
        try:
            await asyncio.sleep(0.05)
        except asyncio.CancelledError:
            self.swallowed += 1
            return frame
        return frame


class SlowMoveArm:
    async def move_to_pose(self, T, timeout):
        await asyncio.sleep(0.2)

    async def stop(self):
        pass


def test_the_monitor_stops_when_the_move_ends_despite_swallowed_cancellations():
    tactile = SwallowingTactile()
    guard = GuardedTouch(SlowMoveArm(), tactile, FlatDepth(), TouchConfig(), WorkspaceBox(), 0.25)

    async def scenario():
        first = await tactile.read(1.0)
        meter = ContactMeter(FlatDepth(), first, TouchConfig())
        return await guard._monitored(guard.arm.move_to_pose(np.eye(4), 1.0), meter, None)

    assert asyncio.run(asyncio.wait_for(scenario(), 5.0)) is None
    assert tactile.swallowed >= 1  # the first cancellation was ignored, a later one ended the monitor
