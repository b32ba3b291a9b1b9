"""Arm.move_linear on the twins: the sim arm on a real-time straight line, the replay arm (emulated),
the Kortex client (ReachPose with a speed constraint, refused before sending)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.config import ArmConfig, NbsConfig
from nbs_edge.drivers.kinova.limits import MotionRefusedError
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ArmFaultError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.sims.replay import McapReplayArm
from tests.kinova.conftest import twin_and_client
from tests.recording.session_builder import build_session


def run(coro, timeout: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


def sim_arm():
    cfg = NbsConfig()
    cfg.sim.realtime_moves = False  # move_linear is timed anyway
    cfg.sim.state_rate_hz = 100.0
    return registry.create("arm", cfg, {})


async def record(arm, states: list) -> None:
    while True:
        states.append(await arm.read(1.0))


def test_sim_arm_moves_on_the_line_at_the_speed():
    async def scenario():
        async with sim_arm() as arm:
            start = (await arm.state()).T_base_tcp
            target = start.copy()
            target[:3, 3] += [0.02, -0.01, -0.02]  # 3 cm
            states: list = []
            rec = asyncio.create_task(record(arm, states))
            t0 = time.monotonic()
            end = await arm.move_linear(target, 0.05, timeout=5.0)
            took = time.monotonic() - t0
            rec.cancel()
            return start, target, end, took, states

    start, target, end, took, states = run(scenario())
    d = target[:3, 3] - start[:3, 3]
    L = np.linalg.norm(d)
    assert np.linalg.norm(end.T_base_tcp[:3, 3] - target[:3, 3]) < 1e-3
    assert 0.9 * L / 0.05 < took < L / 0.05 + 0.5  # timed at the speed (plus the IK before it)
    pts = np.array([s.T_base_tcp[:3, 3] for s in states]) - start[:3, 3]
    along = pts @ d / L
    off = np.linalg.norm(pts - along[:, None] * d / L, axis=1)
    assert len(pts) > 20 and off.max() < 2e-4  # on the straight line
    assert along.min() > -1e-4 and along.max() < L + 1e-4
    R = np.array([s.T_base_tcp[:3, :3] for s in states])
    assert np.abs(R - start[:3, :3]).max() < 2e-3  # orientation held (pure translation)


def test_stop_halts_it_part_way_on_the_line():
    async def scenario():
        async with sim_arm() as arm:
            start = (await arm.state()).T_base_tcp
            target = start.copy()
            target[2, 3] -= 0.04
            move = asyncio.create_task(arm.move_linear(target, 0.02, timeout=10.0))
            while (await arm.read(2.0)).T_base_tcp[2, 3] > start[2, 3] - 1e-4:  # planned (IK), now moving
                pass
            await asyncio.sleep(0.3)
            await arm.stop()
            with pytest.raises(DeviceOperationError, match="stopped"):
                await move
            return start, (await arm.state()).T_base_tcp

    start, now = run(scenario())
    moved = start[2, 3] - now[2, 3]
    assert 0.004 < moved < 0.03 and np.linalg.norm(now[:2, 3] - start[:2, 3]) < 2e-4


def test_a_stop_while_the_move_is_planned_cancels_it():
    async def scenario():
        async with sim_arm() as arm:
            q0 = arm.joint_positions
            target = (await arm.state()).T_base_tcp
            target[2, 3] -= 0.03
            move = asyncio.create_task(arm.move_linear(target, 0.02, timeout=10.0))
            await asyncio.sleep(0)  # the move is solving its IK in a worker thread
            await arm.stop()
            with pytest.raises(DeviceOperationError, match="stopped before it started"):
                await move
            assert np.array_equal(arm.joint_positions, q0)
            move = asyncio.create_task(arm.move_to_pose(target, timeout=10.0))
            await asyncio.sleep(0)
            await arm.emergency_stop()
            with pytest.raises(ArmFaultError, match="emergency stop"):
                await move
            assert np.array_equal(arm.joint_positions, q0)
            await arm.clear_faults()
            await arm.move_linear(target, 0.05, timeout=10.0)  # a later move is not affected
            assert abs((await arm.state()).T_base_tcp[2, 3] - target[2, 3]) < 1e-3

    run(scenario())


def test_refused_before_moving_and_timeout():
    async def scenario():
        async with sim_arm() as arm:
            q0 = arm.joint_positions
            start = (await arm.state()).T_base_tcp
            target = start.copy()
            target[2, 3] -= 0.02
            for speed in (0.0, -0.01, float("nan"), 0.3):  # the cap is arm.max_cartesian_speed_m_s = 0.25
                with pytest.raises(DeviceOperationError, match="Cartesian speed"):
                    await arm.move_linear(target, speed, timeout=5.0)
            outside = start.copy()
            outside[2, 3] = -0.05
            with pytest.raises(DeviceOperationError, match="workspace"):
                await arm.move_linear(outside, 0.05, timeout=5.0)
            far = start.copy()
            far[0, 3] = 0.89  # inside the box, beyond the Gen3's reach
            with pytest.raises(DeviceOperationError, match="unreachable"):
                await arm.move_linear(far, 0.05, timeout=5.0)
            assert np.array_equal(arm.joint_positions, q0)
            with pytest.raises(DeviceTimeoutError, match="timeout"):
                await arm.move_linear(target, 0.01, timeout=0.5)  # needs 2 s
            return start, (await arm.state()).T_base_tcp

    start, now = run(scenario())
    assert 0.002 < start[2, 3] - now[2, 3] < 0.009  # stopped where the timeout caught it


def test_replay_arm_emulates_it_with_the_nearest_recorded_pose(tmp_path):
    capture = build_session(tmp_path / "capture.mcap")

    async def scenario():
        async with McapReplayArm.open(capture.path, speed=1.0, move_speed_m_s=0.25) as arm:
            start = (await arm.state()).T_base_tcp
            target = capture.arm_states[1].T_base_tcp
            with pytest.raises(DeviceOperationError, match="Cartesian speed"):
                await arm.move_linear(target, 0.5, timeout=5.0)
            t0 = time.monotonic()
            state = await arm.move_linear(target, 0.1, timeout=10.0)
            took = time.monotonic() - t0
            assert np.allclose(state.T_base_tcp, target, atol=1e-9)  # the recorded pose (a quaternion round trip)
            assert arm._move_speed == 0.25  # the cap is back
            return np.linalg.norm(target[:3, 3] - start[:3, 3]) / 0.1, took

    expect, took = run(scenario())
    assert expect > 0.05 and 0.8 * expect < took < expect + 0.2


def test_kortex_client_sends_reach_pose_with_the_speed_and_refuses_above_the_cap(kin):
    async def scenario():
        async with twin_and_client(arm_cfg=ArmConfig(max_cartesian_speed_m_s=0.1)) as (twin, client):
            T = await client.get_measured_pose()
            T[:3, 3] += [0.0, 0.0, -0.02]
            sent = len(twin.received)
            with pytest.raises(MotionRefusedError, match="nothing sent"):
                await client.move_linear(T, 0.2, timeout=5.0)
            assert all(name != "ExecuteAction" for _, name in twin.received[sent:])
            t0 = time.monotonic()
            note = await client.move_linear(T, 0.04, timeout=5.0)
            took = time.monotonic() - t0
            assert note.action_event == pb.ACTION_END and "ExecuteAction" in [n for _, n in twin.received[sent:]]
            T_now = await client.get_measured_pose()
            assert np.linalg.norm(T_now[:3, 3] - T[:3, 3]) < 2e-3
            return took

    took = run(scenario())
    assert took >= 0.02 / 0.04 - 0.05  # the twin honours the speed constraint


@pytest.fixture(scope="module")
def kin():
    from nbs_edge.sims.kortex_twin_arm import shared_kinematics

    return shared_kinematics()
