"""The device-facing half of the calibration commands: a rig of HAL devices and what is done with it.

Everything here speaks only the HAL Protocols (``RgbdCamera``, ``Arm``, ``TactileSensor``), so the
same code drives the twins and real devices. The commands hand it the devices of a
:class:`~nbs_edge.hal.rig.Rig` (``registry.build_rig(cfg)``); what a twin's world knows for
checking comes from ``rig.truth.calibration()`` (None on a real rig).

- :func:`capture_still`: a frame taken after the camera has settled (older frames discarded)
- :func:`plan_around_board`: the board located from the current pose, then reachable poses around it
- :func:`visit_poses`: move through planned poses; at each, the measured ``T_base_tcp`` and a still
  frame (a failed move is skipped and named; any other error stops the arm first, then propagates)
- :func:`handheld_views`: frames at an interval while someone moves the board in front of the camera
- :func:`tactile_frames`: no-contact frames of the tactile sensor
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.detect import BoardDetector, BoardView, SkippedView
from nbs_edge.calibration.poses import PlannedPose, PoseSetOptions
from nbs_edge.errors import ArmFaultError, DataError, DeviceOperationError
from nbs_edge.hal.readings import RgbdFrame, TactileFrame


def camera_serial(camera: Any, configured: str | None) -> str | None:
    """The connected camera's serial (drivers and twins expose ``serial``), else the configured one."""
    return getattr(camera, "serial", None) or configured


async def capture_still(camera: Any, discard: int = 1, timeout: float = 5.0) -> RgbdFrame:
    """A frame whose exposure began after this call: frames that arrived before it are passed over, then
    ``discard`` more (the first arrival may have been exposed before the call, e.g. during a move)."""
    t0 = time.monotonic_ns()
    frame = await camera.read(timeout)
    while frame.provenance.t_host_ns <= t0:
        frame = await camera.read(timeout)
    for _ in range(max(0, discard)):
        frame = await camera.read(timeout)
    return frame


@dataclass(frozen=True, eq=False)
class PoseCapture:
    """One visited pose: its name, the arm's measured pose after the move, and the still frame there."""

    name: str
    T_base_tcp: np.ndarray  # [4, 4] measured
    frame: RgbdFrame


ProgressFn = Callable[[int, str, str], None]  # (index, pose name, status)


async def visit_poses(arm: Any, camera: Any, poses: list[PlannedPose], move_timeout: float = 30.0,
                      capture_timeout: float = 5.0, settle_s: float = 0.0, on_pose: ProgressFn | None = None,
                      recorder: Any = None) -> tuple[list[PoseCapture], list[SkippedView]]:
    """Move to each pose, then read the arm's pose and a still frame. A move the arm refuses or cannot
    finish (DeviceOperationError) skips that pose; any other failure stops the arm before it propagates.
    ``recorder`` (a SessionWriter) records each pose's arm state and frame."""
    done: list[PoseCapture] = []
    failed: list[SkippedView] = []
    try:
        for i, pose in enumerate(poses):
            if on_pose is not None:
                on_pose(i, pose.name, "moving")
            try:
                await arm.move_to_pose(pose.T_base_tcp, move_timeout)
            except ArmFaultError:
                raise
            except DeviceOperationError as exc:
                failed.append(SkippedView(pose.name, f"move failed: {exc}"))
                if on_pose is not None:
                    on_pose(i, pose.name, "move failed")
                continue
            if settle_s > 0:
                await asyncio.sleep(settle_s)
            state = await arm.state()  # the arm stands still: its pose before the frame pairs with it
            frame = await capture_still(camera, 1, capture_timeout)
            if recorder is not None:
                recorder.write_arm_state(state)
                recorder.write_rgbd(frame)
            done.append(PoseCapture(pose.name, state.T_base_tcp.copy(), frame))
            if on_pose is not None:
                on_pose(i, pose.name, "captured")
    except BaseException:
        try:
            await arm.stop()
        finally:
            raise
    return done, failed


async def locate_board(camera: Any, arm: Any, spec: BoardSpec, T_tcp_camera: np.ndarray,
                       timeout: float = 30.0) -> np.ndarray:
    """T_base_board [4, 4] estimated from one still frame at the arm's current pose (camera intrinsics,
    nominal hand-eye); DataError when the camera does not see the board there. The timeout is generous:
    this is usually the camera's first frame (auto exposure, a twin's first render)."""
    from nbs_edge.calibration.pnp import board_pose

    state = await arm.state()
    frame = await capture_still(camera, 1, timeout)
    det = BoardDetector(spec).detect("start", frame.color)
    if not isinstance(det, BoardView):
        raise DataError(f"the camera does not see the board from the arm's current pose ({det.reason}); move the "
                        "arm so that it does, then run again")
    pose = board_pose(det, spec, frame.intrinsics)
    return state.T_base_tcp @ np.asarray(T_tcp_camera, dtype=np.float64) @ pose.T_camera_board


async def plan_around_board(rig: Any, cfg: Any, spec: BoardSpec, opts: PoseSetOptions) -> list[PlannedPose]:
    """Reachable poses around the board that the camera sees from the arm's current pose (planning runs in a
    worker thread, the event loop keeps serving the devices)."""
    from nbs_edge.calibration.poses import plan_board_poses

    X = np.asarray(cfg.hand_eye.T_tcp_camera, dtype=np.float64)
    T_base_board = await locate_board(rig.camera, rig.arm, spec, X)
    q_now = (await rig.arm.state()).joint_positions
    intrinsics = rig.camera.intrinsics

    def plan() -> list[PlannedPose]:
        import torch

        from nbs_edge.planning.kinematics import Gen3Kinematics

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # batched IK is tiny: one thread is much faster on a loaded 2-core box
        try:
            kin = Gen3Kinematics(cfg.planning)
            return plan_board_poses(T_base_board, spec.corner_points(), intrinsics, X, kin, cfg.planning,
                                    cfg.arm.workspace, opts, q_now)
        finally:
            torch.set_num_threads(threads)

    return await asyncio.to_thread(plan)


async def handheld_views(camera: Any, detector: BoardDetector, n: int, interval_s: float = 1.0,
                         timeout_s: float = 300.0, min_new_cells: int = 2,
                         on_view: Callable[[str, BoardView | SkippedView, int, float], None] | None = None,
                         ) -> list[tuple[str, np.ndarray]]:
    """Frames (name, RGB) while the board is moved in front of the camera: one every ``interval_s`` that
    shows the board over at least ``min_new_cells`` image cells not covered yet (8 x 6 grid), until ``n``
    are kept or ``timeout_s`` passes. ``on_view(name, detection, kept, coverage)`` reports every frame
    looked at, with the fraction of image cells covered so far."""
    kept: list[tuple[str, np.ndarray]] = []
    covered = np.zeros((6, 8), bool)
    t_end = time.monotonic() + timeout_s
    k = 0
    while len(kept) < n and time.monotonic() < t_end:
        frame = await camera.read(max(2.0, interval_s * 4))
        name = f"view-{k:03d}"
        k += 1
        det = detector.detect(name, frame.color)
        if isinstance(det, BoardView):
            h, w = frame.color.shape[:2]
            cells = np.zeros_like(covered)
            i = np.clip((det.corners_cv[:, 1] + 0.5) / h * 6, 0, 5).astype(int)
            j = np.clip((det.corners_cv[:, 0] + 0.5) / w * 8, 0, 7).astype(int)
            cells[i, j] = True
            if int((cells & ~covered).sum()) >= min_new_cells or len(kept) < 3:
                kept.append((name, frame.color))
                covered |= cells
        if on_view is not None:
            on_view(name, det, len(kept), float(covered.mean()))
        await asyncio.sleep(interval_s)
    return kept


async def tactile_frames(tactile: Any, n: int, timeout: float = 5.0) -> list[TactileFrame]:
    """``n`` consecutive fresh frames of the tactile sensor."""
    return [await tactile.read(timeout) for _ in range(n)]


__all__ = ["PoseCapture", "camera_serial", "capture_still", "handheld_views", "locate_board", "plan_around_board",
           "tactile_frames", "visit_poses"]
