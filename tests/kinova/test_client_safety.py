"""Safety: refusal before sending, e-stop past pending requests, lost connection mid-move, no secrets in logs."""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np
import pytest

from nbs_edge.config import ArmConfig, WorkspaceBox
from nbs_edge.drivers.kinova.client import KortexConnectionLost
from nbs_edge.drivers.kinova.codec import UID
from nbs_edge.drivers.kinova.limits import MotionRefusedError
from nbs_edge.errors import DeviceOperationError
from nbs_edge.geometry import make_pose
from nbs_edge.sims.kortex_server import TwinFaults
from nbs_edge.sims.kortex_twin_arm import HOME_DEG
from tests.kinova.conftest import PASSWORD, USER, run, twin_and_client

HOME = np.radians(HOME_DEG)
MOTION_RPCS = {"ExecuteAction", "ExecuteActionFromReference", "PlayCartesianTrajectory", "PlayJointTrajectory"}


def test_refused_moves_put_nothing_on_the_wire(kin):
    cfg = ArmConfig(workspace=WorkspaceBox(min_xyz=(0.2, -0.5, 0.2), max_xyz=(0.8, 0.5, 0.9)),
                    max_joint_speed_rad_s=0.5, max_cartesian_speed_m_s=0.1, max_cartesian_accel_m_s2=0.5)

    async def scenario():
        async with twin_and_client(arm_cfg=cfg) as (twin, client):
            T = await client.get_measured_pose()  # Home, inside the box
            outside = make_pose(T[:3, :3], [1.2, 0.0, 0.5])
            cases = [
                lambda: client.reach_pose(outside, 5.0),
                lambda: client.reach_pose(T, 5.0, speed=0.11),
                lambda: client.reach_pose(T, 5.0, speed=0.05, accel=0.6),
                lambda: client.reach_pose(np.full((4, 4), np.nan), 5.0),
                lambda: client.reach_joint_angles(HOME, 5.0, speed=0.51),
                lambda: client.reach_joint_angles(np.zeros(7), 5.0),  # straight up: TCP above the box (1.19 m)
                lambda: client.reach_joint_angles(HOME + np.array([0, 2.5, 0, 0, 0, 0, 0]), 5.0),  # joint 2 limit
                lambda: client.reach_joint_angles(HOME + np.array([0, 0, 0, 0, 0, 1.3, 0]), 5.0),  # joint 6 limit
            ]
            before = len(twin.received)
            for make in cases:
                with pytest.raises(MotionRefusedError, match="nothing sent"):
                    await make()
            sent = {n for _, n in twin.received[before:]}
            assert not (sent & MOTION_RPCS), sent
            # the same client still moves within the limits
            await client.reach_joint_angles(HOME + 0.05, 5.0, speed=0.4)
            assert "ExecuteAction" in {n for _, n in twin.received[before:]}

    run(scenario())


def test_joint_path_leaving_the_box_is_refused(kin):
    # Home and a target both inside the box, but joint 2 swinging 120 degrees lifts the TCP through its top
    cfg = ArmConfig(workspace=WorkspaceBox(min_xyz=(-0.9, -0.9, 0.0), max_xyz=(0.9, 0.9, 0.7)))

    async def scenario():
        async with twin_and_client(arm_cfg=cfg) as (twin, client):
            target = HOME.copy()
            target[1] = HOME[1] - np.radians(120)
            z_end = kin.fk(target)[0, 2, 3]
            path = kin.fk(HOME[None] + np.linspace(0, 1, 16)[:, None] * (target - HOME)[None])[:, 2, 3]
            assert z_end <= 0.7 < path.max()  # premise of the test
            with pytest.raises(MotionRefusedError, match="path sample"):
                await client.reach_joint_angles(target, 5.0)
            assert "ExecuteAction" not in {n for _, n in twin.received}

    run(scenario())


def test_emergency_stop_overtakes_pending_requests(kin):
    async def scenario():
        async with twin_and_client(max_in_flight=2) as (twin, client):
            twin.faults.response_delay_s[UID.GetMeasuredJointAngles] = 1.5
            pending = [asyncio.ensure_future(client.get_measured_joint_angles()) for _ in range(6)]
            await asyncio.sleep(0.1)  # 2 in flight, 4 queued behind the in-flight limit
            move = asyncio.ensure_future(client.reach_joint_angles(HOME + 0.5, 10.0, speed=0.2, q_now=HOME))
            await asyncio.sleep(0.3)
            t0 = time.monotonic()
            await client.emergency_stop()
            assert time.monotonic() - t0 < 1.0  # did not wait for the 1.5 s replies
            assert twin.arm.estopped and not twin.arm.moving
            assert not all(p.done() for p in pending)
            for task in (*pending, move):
                task.cancel()
            await asyncio.gather(*pending, move, return_exceptions=True)

    run(scenario())


def test_lost_connection_mid_move_stops_with_a_clear_error(kin):
    async def scenario():
        faults = TwinFaults(drop_connection_after_s=0.3)
        async with twin_and_client(faults=faults) as (twin, client):
            t0 = time.monotonic()
            with pytest.raises(KortexConnectionLost, match="connection lost"):
                await client.reach_joint_angles(HOME + 0.8, timeout=3.0, speed=0.4)
            assert time.monotonic() - t0 < 3.0  # well within the move timeout
            await asyncio.sleep(0.05)
            assert not twin.arm.moving  # the twin stopped the session's motion
            q1 = twin.arm.q()
            await asyncio.sleep(0.2)
            assert np.allclose(q1, twin.arm.q())
            assert not client.connected
            with pytest.raises(DeviceOperationError):
                await client.get_arm_state()

    run(scenario())


def test_silent_controller_counts_as_lost_within_the_timeout(kin):
    async def scenario():
        async with twin_and_client(dead_after_s=0.5) as (twin, client):
            twin.faults.ignore_uids |= {UID.KeepAlive, UID.ExecuteAction}  # a controller that went quiet
            t0 = time.monotonic()
            with pytest.raises(KortexConnectionLost, match="silent"):
                await client.reach_joint_angles(HOME + 0.3, timeout=3.0)
            assert time.monotonic() - t0 < 2.9  # before the 3 s move timeout

    run(scenario())


def test_credentials_never_logged(kin, caplog):
    caplog.set_level(logging.DEBUG)

    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            client.udp.start_cyclic(100, lambda fb: None)
            await client.reach_joint_angles(HOME + 0.05, 5.0)
            twin.faults.error_replies[UID.GetArmState] = (1, 12)
            with pytest.raises(DeviceOperationError) as e:
                await client.get_arm_state()
            assert USER not in str(e.value) and PASSWORD not in str(e.value)

    run(scenario())
    assert caplog.records, "expected the session to log something"
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert USER not in text and PASSWORD not in text
