"""Every Arm implementation behaves the same: state, moves that complete or raise, stop, e-stop latch."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from nbs_edge.geometry import make_pose
from nbs_edge.hal import Arm, ArmState, DeviceOperationError, NotConnectedError
from tests.contract.conftest import made, run


def test_is_an_arm_and_guards(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            assert isinstance(arm, Arm)
            with pytest.raises(NotConnectedError):
                await arm.state()
            with pytest.raises(NotConnectedError):
                await arm.move_joints(np.zeros(7), timeout=1.0)

    run(scenario())


def test_state_is_consistent(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            await arm.connect()
            s = await arm.state()
            assert isinstance(s, ArmState)
            assert s.joint_positions.shape == (arm.dof,)
            assert s.provenance.device_id == arm.device_id
            assert not s.in_fault
            R = s.T_base_tcp[:3, :3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)

    run(scenario())


def test_move_to_current_pose_completes(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            await arm.connect()
            s = await arm.state()
            after = await asyncio.wait_for(arm.move_to_pose(s.T_base_tcp, timeout=20.0), 30.0)
            assert np.linalg.norm(after.T_base_tcp[:3, 3] - s.T_base_tcp[:3, 3]) < 0.01

    run(scenario())


def test_unreachable_pose_raises_instead_of_hanging(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            await arm.connect()
            far = make_pose(np.eye(3), [3.0, 0.0, 0.5])
            with pytest.raises(DeviceOperationError):
                await asyncio.wait_for(arm.move_to_pose(far, timeout=10.0), 30.0)
            s = await arm.state()  # still usable afterwards
            assert not s.in_fault

    run(scenario())


def test_emergency_stop_latches_until_cleared(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            await arm.connect()
            await arm.stop()  # stopping an idle arm is fine
            s = await arm.state()
            await arm.emergency_stop()
            assert (await arm.state()).in_fault
            with pytest.raises(DeviceOperationError):
                await arm.move_to_pose(s.T_base_tcp, timeout=5.0)
            await arm.clear_faults()
            assert not (await arm.state()).in_fault

    run(scenario())


def test_move_linear_to_the_current_pose_completes_and_an_absurd_speed_is_refused(arm_factory):
    async def scenario():
        async with made(arm_factory) as arm:
            await arm.connect()
            s = await arm.state()
            after = await asyncio.wait_for(arm.move_linear(s.T_base_tcp, 0.02, timeout=20.0), 30.0)
            assert np.linalg.norm(after.T_base_tcp[:3, 3] - s.T_base_tcp[:3, 3]) < 0.01
            T = s.T_base_tcp.copy()
            T[2, 3] += 0.02
            with pytest.raises(DeviceOperationError):
                await asyncio.wait_for(arm.move_linear(T, 100.0, timeout=10.0), 30.0)  # above every speed cap
            now = await arm.state()
            assert np.linalg.norm(now.T_base_tcp[:3, 3] - s.T_base_tcp[:3, 3]) < 0.01  # refused before moving

    run(scenario())
