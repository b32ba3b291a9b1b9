"""Client against the twin: session, sessionId copy, keep-alive, frames captured from the twin, RPCs."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from nbs_edge.drivers.kinova.client import KortexClient, KortexError
from nbs_edge.drivers.kinova.codec import UID, FrameType, SubError
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import DeviceUnavailableError
from nbs_edge.sims.kortex_server import KortexTwinServer
from nbs_edge.sims.kortex_twin_arm import HOME_DEG, TwinArm
from tests.kinova.conftest import PASSWORD, USER, raw_exchange, request_bytes, run, twin_and_client


def test_session_ids_and_close(kin):
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            assert client.session_id != 0 and client.udp is not None
            assert client.udp.session_id not in (0, client.session_id)  # UDP has its own session
            await client.get_arm_state()
            names = [n for _, n in twin.received]
            assert names[0] == "CreateSession"
        assert [n for _, n in twin.received][-1] == "CloseSession"
        assert not client.connected

    run(scenario())


def test_frame_captured_from_twin_has_the_expected_header(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            from nbs_edge.drivers.kinova.proto import pb as _pb

            info = _pb.CreateSessionInfo(username=USER, password=PASSWORD, session_inactivity_timeout=60000,
                                         connection_inactivity_timeout=2000).SerializeToString()
            data = request_bytes(UID.CreateSession, info, message_id=1) + request_bytes(
                UID.GetMeasuredJointAngles, message_id=0xFFFF, session_id=0)
            frames = await raw_exchange(twin.port, data)
            assert len(frames) == 2
            create, joints = sorted(frames, key=lambda f: f.header.message_id)
            for f in (create, joints):
                h = f.header
                assert (h.header_version, h.frame_type, h.device_id, h.error_code, h.sub_error_code) == (
                    1, FrameType.RESPONSE, 0, 0, 0)
                assert h.service_version == 1 and h.session_id == create.header.session_id != 0
            assert create.header.uid == UID.CreateSession and create.payload == b""
            assert joints.header.message_id == 0xFFFF and joints.header.uid == UID.GetMeasuredJointAngles
            deg = [ja.value for ja in joints.parse(pb.JointAngles).joint_angles]
            assert np.allclose(deg, HOME_DEG, atol=1e-3)

    run(scenario())


def test_keepalive_runs_while_idle_and_while_a_slow_rpc_is_pending(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            twin.faults.response_delay_s[UID.GetArmState] = 0.8
            slow = asyncio.ensure_future(client.get_arm_state())
            await asyncio.sleep(0.9)
            assert await slow == pb.ARMSTATE_SERVOING_READY
            t = [ts for ts, n in twin.received if n == "KeepAlive"]
            assert len(t) >= 4, t
            gaps = np.diff(t)
            assert gaps.max() < 0.6  # on cadence; a keep-alive blocked by the RPC would gap >= 0.8 s
            assert client.stats.keepalives_missed == 0

    run(scenario())


def test_message_ids_wrap_and_replies_match(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            client._msg_id = 0xFFFD
            for _ in range(5):
                assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
            assert client._msg_id < 10  # wrapped through 0

    run(scenario())


def test_out_of_order_replies_resolve_by_message_id(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            twin.faults.reverse_batch = 4
            qs = [np.radians(HOME_DEG) + 0.05 * k for k in range(4)]
            Ts = await asyncio.gather(*(client.compute_fk(q) for q in qs))
            twin.faults.reverse_batch = 0
            for q, T in zip(qs, Ts, strict=True):
                assert np.allclose(T[:3, 3], kin.fk(q)[0, :3, 3], atol=1e-4)
            assert len({round(T[0, 3], 5) for T in Ts}) == 4

    run(scenario())


def test_fk_euler_convention_pinned_against_the_twin(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            rng = np.random.default_rng(0)
            for q in [np.radians(HOME_DEG), *rng.uniform(-1.2, 1.2, (4, 7))]:
                T = await client.compute_fk(q)
                ref = kin.fk(q)[0]
                assert np.allclose(T[:3, 3], ref[:3, 3], atol=1e-5)
                assert np.allclose(T[:3, :3], ref[:3, :3], atol=1e-5)
            T = await client.get_measured_pose()
            assert np.allclose(T[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-5)
            q_ik = await client.compute_ik(T, guess=np.radians(HOME_DEG) + 0.05)
            assert np.allclose(kin.fk(q_ik)[0][:3, 3], T[:3, 3], atol=2e-3)

    run(scenario())


def test_wrong_password_and_unreachable_port(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            client = KortexClient("127.0.0.1", twin.port)
            with pytest.raises(KortexError) as e:
                await client.connect(USER, "wrong", udp=False)
            assert e.value.sub == SubError.INVALID_PASSWORD and PASSWORD not in str(e.value)
            assert not client.connected
        with pytest.raises(DeviceUnavailableError):
            await KortexClient("127.0.0.1", twin.port).connect(USER, PASSWORD, connect_timeout=1.0)

    run(scenario())


def test_cyclic_feedback_over_udp(kin):
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            got: list[pb.Feedback] = []
            client.udp.start_cyclic(200.0, got.append)
            await asyncio.sleep(0.5)
            client.udp.stop_cyclic()
            stats = client.udp.stats
            assert 20 <= stats.received <= 110 and stats.sent >= stats.received
            assert stats.received + stats.missed_deadlines >= stats.sent - 1
            assert len(got[-1].actuators) == 7
            assert np.allclose([a.position for a in got[-1].actuators], HOME_DEG, atol=1e-3)
            # a twin that stops answering: every cycle becomes a missed deadline
            twin._udp.pause_reading()
            client.udp.start_cyclic(200.0, got.append)
            await asyncio.sleep(0.25)
            client.udp.stop_cyclic()
            assert client.udp.stats.received == 0 and client.udp.stats.missed_deadlines >= 30

    run(scenario())


def test_notifications_route_by_handle_and_stop_after_unsubscribe(kin):
    async def scenario():
        async with twin_and_client() as (twin, client):
            states: list[int] = []
            actions_a: list[int] = []
            actions_b: list[int] = []
            h_state = await client.subscribe(UID.OnNotificationArmStateTopic, lambda n: states.append(n.active_state))
            h_a = await client.subscribe(UID.OnNotificationActionTopic, lambda n: actions_a.append(n.action_event))
            h_b = await client.subscribe(UID.OnNotificationActionTopic, lambda n: actions_b.append(n.action_event))
            assert len({h_state, h_a, h_b}) == 3
            await client.emergency_stop()
            await client.clear_faults()
            await asyncio.sleep(0.05)
            assert states == [pb.ARMSTATE_IN_FAULT, pb.ARMSTATE_SERVOING_READY]
            await client.unsubscribe(UID.OnNotificationActionTopic, h_b)
            await client.reach_joint_angles(np.radians(HOME_DEG) + 0.05, timeout=5.0)
            assert actions_a == [pb.ACTION_START, pb.ACTION_END] and actions_b == []
            with pytest.raises(KortexError, match="INVALID_PARAM"):
                await client.unsubscribe(UID.OnNotificationActionTopic, h_b)  # twin: no such handle any more

    run(scenario())
