"""Motions through the client: START then END, completion by notification, Home, faults and timeouts."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge.drivers.kinova.client import ActionAborted, KortexArmFault
from nbs_edge.drivers.kinova.codec import UID, SubError
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ArmFaultError, DeviceTimeoutError
from nbs_edge.sims.kortex_twin_arm import HOME_DEG
from tests.kinova.conftest import run, twin_and_client

HOME = np.radians(HOME_DEG)


def test_joint_move_start_then_end_and_arrives(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            events: list[int] = []
            await client.subscribe(UID.OnNotificationActionTopic, lambda n: events.append(n.action_event))
            target = HOME + np.array([0.3, 0.1, 0.0, 0.1, 0.0, -0.1, 0.2])
            t0 = time.monotonic()
            note = await client.reach_joint_angles(target, timeout=5.0, speed=0.6)
            took = time.monotonic() - t0
            assert note.action_event == pb.ACTION_END
            assert events == [pb.ACTION_START, pb.ACTION_END]
            assert took >= 0.3 / 0.6 - 0.05  # the move took time at the requested speed
            q = await client.get_measured_joint_angles()
            assert np.allclose(np.cos(q - target), 1.0, atol=1e-8)

    run(scenario())


def test_pose_move_and_home(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            T = await client.get_measured_pose()
            T[:3, 3] += [0.03, -0.02, 0.04]
            note = await client.reach_pose(T, timeout=10.0, speed=0.2)
            assert note.action_event == pb.ACTION_END
            T_now = await client.get_measured_pose()
            assert np.linalg.norm(T_now[:3, 3] - T[:3, 3]) < 2e-3
            await client.home(timeout=10.0)
            assert np.allclose(np.cos(await client.get_measured_joint_angles() - HOME), 1.0, atol=1e-8)

    run(scenario())


def test_arm_fault_during_move_raises_arm_fault(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            twin.faults.arm_fault_after_s = 0.1
            with pytest.raises(ArmFaultError) as e:
                await client.reach_joint_angles(HOME + 0.3, timeout=5.0)
            assert e.value.abort_details == SubError.ROBOT_IN_FAULT
            twin.faults.arm_fault_after_s = None
            with pytest.raises(KortexArmFault):  # latched: refused by the controller
                await client.reach_joint_angles(HOME, timeout=5.0)
            await client.clear_faults()
            await client.reach_joint_angles(HOME, timeout=5.0)

    run(scenario())


def test_stalled_notification_times_out_and_stops(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            twin.faults.stall_action_notifications = True
            t0 = time.monotonic()
            with pytest.raises(DeviceTimeoutError, match="StopAction sent"):
                await client.reach_joint_angles(HOME + 0.05, timeout=0.6)
            assert 0.55 < time.monotonic() - t0 < 2.0
            assert "StopAction" in [n for _, n in twin.received]

    run(scenario())


def test_injected_error_reply_and_delayed_reply(kin):
    async def scenario():
        async with twin_and_client(request_timeout=0.3) as (twin, client):
            twin.faults.error_replies[UID.ExecuteAction] = (3, SubError.ROBOT_MOVEMENT_IN_PROGRESS)
            with pytest.raises(Exception, match="ROBOT_MOVEMENT_IN_PROGRESS"):
                await client.reach_joint_angles(HOME + 0.05, timeout=2.0)
            twin.faults.error_replies.clear()
            twin.faults.response_delay_s[UID.GetArmState] = 1.0
            with pytest.raises(DeviceTimeoutError, match="GetArmState"):
                await client.get_arm_state()
            await asyncio.sleep(0.8)  # the late reply arrives: dropped as unknown, nothing breaks
            assert client.stats.unknown_replies == 1
            twin.faults.response_delay_s.clear()
            assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY

    run(scenario())


def test_stop_aborts_a_running_move(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            move = asyncio.ensure_future(client.reach_joint_angles(HOME + 0.5, timeout=5.0, speed=0.3))
            await asyncio.sleep(0.3)
            await client.stop()
            with pytest.raises(ActionAborted):
                await move
            q1 = await client.get_measured_joint_angles()
            await asyncio.sleep(0.2)
            assert np.allclose(q1, await client.get_measured_joint_angles())  # stopped, not moving

    run(scenario())


def test_silence_past_the_connection_timeout_stops_the_move(kin):
    async def scenario():
        async with twin_and_client(connection_inactivity_ms=300) as (twin, client):
            # with keep-alive running a move longer than the inactivity timeout completes
            await client.reach_joint_angles(HOME + 0.3, timeout=5.0, speed=0.4)
            client.keepalive_paused = True
            t0 = time.monotonic()
            with pytest.raises(ActionAborted):
                await client.reach_joint_angles(HOME, timeout=5.0, speed=0.1)  # 3 s move
            assert time.monotonic() - t0 < 2.0
            assert not twin.arm.moving
            client.keepalive_paused = False

    run(scenario())
