"""Twins: the arm's timing, limits, stops and injected faults; the camera renders at the arm's pose."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.errors import ArmFaultError, DataError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.geometry import rotation_angle
from nbs_edge.hal import ArmMode
from nbs_edge.sims.devices import SimArm, SimCamera, SimTactile, SimWorld
from nbs_edge.sims.sim_arm import KIN_CONTEXT_KEY
from tests.sims.conftest import fast_cfg, kinematics


def _devices(realtime: bool = False, scale: float = 1.0):
    cfg = fast_cfg()
    cfg.sim.realtime_moves = realtime
    cfg.sim.move_speed_scale = scale
    cfg.tactile.type = "sim"
    ctx = {KIN_CONTEXT_KEY: kinematics()}
    arm = registry.create("arm", cfg, ctx)
    cam = registry.create("camera", cfg, ctx)
    tac = registry.create("tactile", cfg, ctx)
    assert isinstance(arm, SimArm) and isinstance(cam, SimCamera) and isinstance(tac, SimTactile)
    assert arm.world is cam.world is tac.world is ctx["sim_world"]
    return cfg, arm, cam, tac


def test_camera_renders_at_the_arm_pose_with_a_noisy_reported_pose():
    async def scenario():
        cfg, arm, cam, _ = _devices()
        async with arm, cam:
            state = await arm.state()
            T_true = state.T_base_tcp @ np.asarray(cfg.hand_eye.T_tcp_camera)
            frame = await cam.read(5.0)
            view = cam.ground_truth(frame.provenance.seq)
            assert np.allclose(view.T_base_camera_true, T_true, atol=1e-9)
            err = np.linalg.norm(frame.T_base_camera[:3, 3] - T_true[:3, 3])
            assert 0 < err < 0.02  # reported pose differs by the configured few mm
            assert view.truth.object_mask.sum() > 50  # the start pose looks at the object
            # move: later frames show the new pose
            target = state.T_base_tcp.copy()
            target[:3, 3] += [0.04, 0.05, 0.02]
            await arm.move_to_pose(target, timeout=10.0)
            for _ in range(3):
                frame = await cam.read(5.0)
            view = cam.ground_truth(frame.provenance.seq)
            moved = arm.world.T_base_tcp @ np.asarray(cfg.hand_eye.T_tcp_camera)
            assert np.allclose(view.T_base_camera_true, moved, atol=1e-9)
            assert np.linalg.norm(arm.world.T_base_tcp[:3, 3] - target[:3, 3]) < 1.5e-3

    asyncio.run(scenario())


def test_realtime_move_takes_the_gen3_time():
    async def scenario():
        _, arm, _, _ = _devices(realtime=True, scale=4.0)
        async with arm:
            q0 = arm.joint_positions
            q1 = q0.copy()
            q1[0] += 0.6  # joint 1 at min(1.3963, 0.8 cap) * 4 rad/s, cubic profile: 1.5 * 0.6 / 3.2 s
            expected = 1.5 * 0.6 / (0.8 * 4.0)
            assert arm.move_duration(q1) == pytest.approx(expected)
            seen = []

            async def watch():
                while True:
                    seen.append((await arm.read(2.0)).mode)

            watcher = asyncio.create_task(watch())
            t0 = time.monotonic()
            state = await arm.move_joints(q1, timeout=10.0)
            took = time.monotonic() - t0
            watcher.cancel()
            assert expected * 0.95 < took < expected + 0.25
            assert np.allclose(state.joint_positions, q1) and state.mode == ArmMode.IDLE
            assert ArmMode.MOVING in seen

    asyncio.run(scenario())


def test_limits_unreachable_and_timeouts():
    async def scenario():
        _, arm, _, _ = _devices()
        async with arm:
            q = arm.joint_positions
            bad = q.copy()
            bad[1] = 2.5  # joint 2 limit is 2.24 rad
            with pytest.raises(DeviceOperationError, match="joints \\[2\\]"):
                await arm.move_joints(bad, 5.0)
            with pytest.raises(DataError):
                await arm.move_joints(np.zeros(6), 5.0)
            T = (await arm.state()).T_base_tcp.copy()
            T[:3, 3] = [0.0, 0.0, 1.19]  # inside the workspace box, beyond the arm's reach
            with pytest.raises(DeviceOperationError, match="unreachable"):
                await arm.move_to_pose(T, 5.0)
            assert np.allclose(arm.joint_positions, q)  # nothing moved
            far = q.copy()
            far[0] += 1.5
            with pytest.raises(DeviceTimeoutError):
                await arm.move_joints(far, timeout=0.5)
            part = arm.joint_positions
            assert q[0] < part[0] < far[0]  # stopped on the way
            assert not (await arm.state()).in_fault

    asyncio.run(scenario())


def test_stop_and_emergency_stop_during_a_realtime_move():
    async def scenario():
        _, arm, _, _ = _devices(realtime=True, scale=1.0)
        async with arm:
            q1 = arm.joint_positions
            q1[0] += 1.0
            move = asyncio.create_task(arm.move_joints(q1, timeout=10.0))
            await asyncio.sleep(0.3)
            await arm.stop()
            with pytest.raises(DeviceOperationError, match="stopped"):
                await move
            assert not (await arm.state()).in_fault
            move = asyncio.create_task(arm.move_joints(q1, timeout=10.0))
            await asyncio.sleep(0.3)
            await arm.emergency_stop()
            with pytest.raises(ArmFaultError):
                await move
            assert (await arm.state()).mode == ArmMode.ESTOP
            with pytest.raises(ArmFaultError):
                await arm.move_joints(q1, 10.0)
            await arm.clear_faults()
            assert not (await arm.state()).in_fault

    asyncio.run(scenario())


def test_fault_injection_hooks():
    async def scenario():
        _, arm, _, _ = _devices()
        async with arm:
            q0 = arm.joint_positions
            q1 = q0.copy()
            q1[2] += 0.5
            arm.fail_next_move("gripper says no")
            with pytest.raises(DeviceOperationError, match="gripper says no"):
                await arm.move_joints(q1, 5.0)
            assert np.allclose(arm.joint_positions, q0)
            arm.fault_during_next_move(0.5, "joint 3 overcurrent")
            with pytest.raises(ArmFaultError, match="overcurrent"):
                await arm.move_joints(q1, 5.0)
            mid = arm.joint_positions
            assert q0[2] < mid[2] < q1[2]
            state = await arm.state()
            assert state.mode == ArmMode.FAULT and state.faults == ("joint 3 overcurrent",)
            with pytest.raises(ArmFaultError):
                await arm.move_joints(q1, 5.0)
            await arm.clear_faults()
            done = await arm.move_joints(q1, 5.0)
            assert np.allclose(done.joint_positions, q1)

    asyncio.run(scenario())


def test_tactile_twin_follows_the_arm_and_touches_the_table():
    async def scenario():
        cfg, arm, _, tac = _devices()
        async with arm, tac:
            frame = await tac.read(5.0)
            assert frame.calibration_id == "sim-densetact" and frame.camera is not None
            assert not tac.ground_truth().in_contact
            # gel pointing straight down (sensor z = -base z), its centre 8 mm above the table top
            T_sensor = np.diag([1.0, -1.0, -1.0, 1.0])
            T_sensor[:3, 3] = [0.35, 0.2, 0.008]
            arm.world.set_tcp_pose(T_sensor @ np.linalg.inv(arm.world.T_tcp_sensor))
            for _ in range(2):
                frame = await tac.read(5.0)
            gt = tac.ground_truth(frame.provenance.seq)
            assert gt is tac.ground_truth() and gt.in_contact
            with pytest.raises(DataError, match="gone"):
                tac.ground_truth(frame.provenance.seq + 100)
            assert np.allclose(gt.contact_points_base[:, 2], 0.0, atol=2e-3)
            assert rotation_angle(frame.T_base_sensor[:3, :3].T @ T_sensor[:3, :3]) < 1e-9

    asyncio.run(scenario())


def test_world_is_shared_and_ground_truth_errors_are_clear():
    cfg = fast_cfg()
    ctx: dict = {}
    w = SimWorld.shared(cfg, ctx)
    assert SimWorld.shared(cfg, ctx) is w
    cam = SimCamera(w)
    with pytest.raises(DataError, match="no frame"):
        cam.ground_truth()
