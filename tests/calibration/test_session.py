"""The device-facing half with stand-in devices: still frames after a move, failed moves skipped by name,
the arm stopped on any other failure, hand-held views kept by new coverage."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.detect import BoardDetector
from nbs_edge.calibration.poses import PlannedPose
from nbs_edge.calibration.session import capture_still, handheld_views, visit_poses
from nbs_edge.errors import DeviceOperationError, ProtocolError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance, RgbdFrame
from tests.calibration.conftest import rendered


class FakeCamera:
    """Frames from a list of images, one per read; ``stale`` frames carry an arrival time in the past."""

    def __init__(self, images, stale=0):
        self.images, self.k, self.stale = images, 0, stale
        h, w = images[0].shape[:2]
        self.intrinsics = PinholeCamera.from_fov(w, h, 60.0)

    async def read(self, timeout):
        await asyncio.sleep(0)
        img = self.images[self.k % len(self.images)]
        prov = Provenance.now("cam", self.k)
        if self.k < self.stale:
            prov = Provenance("cam", self.k, time.monotonic_ns() - 10**9)
        self.k += 1
        return RgbdFrame(img, np.zeros(img.shape[:2], np.float32), self.intrinsics, prov)


class FakeArm:
    def __init__(self, refuse=(), explode=None):
        self.refuse, self.explode, self.stopped, self.T = set(refuse), explode, 0, np.eye(4)

    async def move_to_pose(self, T, timeout):
        i = int(T[0, 3])
        if i == self.explode:
            raise ProtocolError("garbled frame")
        if i in self.refuse:
            raise DeviceOperationError(f"target {i} unreachable")
        self.T = T

    async def state(self):
        return ArmState(np.zeros(7), self.T.copy(), ArmMode.IDLE, Provenance.now("arm", 0))

    async def stop(self):
        self.stopped += 1


def _poses(n):
    out = []
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = i
        out.append(PlannedPose(f"pose-{i:02d}", T, T, np.zeros(7)))
    return out


def test_capture_still_passes_over_frames_that_arrived_before_it():
    imgs = [np.full((8, 8, 3), v, np.uint8) for v in range(6)]
    frame = asyncio.run(capture_still(FakeCamera(imgs, stale=2), discard=1))
    assert frame.provenance.seq == 3  # 0, 1 stale; 2 arrived after the call but may be exposed before; 3


def test_failed_moves_are_skipped_by_name_and_the_rest_captured():
    imgs = [np.zeros((8, 8, 3), np.uint8)]
    seen = []
    caps, failed = asyncio.run(visit_poses(FakeArm(refuse={1}), FakeCamera(imgs), _poses(3),
                                           on_pose=lambda i, n, s: seen.append((n, s))))
    assert [c.name for c in caps] == ["pose-00", "pose-02"] and caps[1].T_base_tcp[0, 3] == 2
    assert [f.name for f in failed] == ["pose-01"] and "unreachable" in failed[0].reason
    assert ("pose-01", "move failed") in seen and ("pose-02", "captured") in seen


def test_any_other_failure_stops_the_arm_first():
    arm = FakeArm(explode=1)
    with pytest.raises(ProtocolError):
        asyncio.run(visit_poses(arm, FakeCamera([np.zeros((8, 8, 3), np.uint8)]), _poses(3)))
    assert arm.stopped == 1


def test_handheld_keeps_views_that_cover_new_image_cells():
    s = rendered("intrinsics", 14)
    blank = np.zeros_like(s.images[0])
    same = [s.images[0]] * 4  # the board held still: after three views nothing new
    stream = [blank, *same, *s.images[1:6]]
    reports = []
    kept = asyncio.run(handheld_views(FakeCamera(stream), BoardDetector(BoardSpec()), n=6, interval_s=0.0,
                                      timeout_s=30.0, on_view=lambda *a: reports.append(a)))
    names = [n for n, _ in kept]
    assert len(kept) == 6 and "view-000" not in names  # the blank frame is never kept
    assert names[:3] == ["view-001", "view-002", "view-003"] and "view-004" not in names
    assert reports[0][1].reason.startswith("no board markers") and reports[-1][3] > reports[1][3] > 0
