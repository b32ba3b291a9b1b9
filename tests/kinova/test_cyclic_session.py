"""The UDP cyclic session lost (the twin expires it, as a controller's session timeout does): the client
re-opens it with back-off and reports it; when it cannot, a typed CyclicSessionLost and a failure event."""

from __future__ import annotations

import asyncio
import logging

import pytest

from nbs_edge.drivers.kinova.client import CyclicEvent, CyclicSessionLost
from nbs_edge.drivers.kinova.codec import FrameHeader, FrameType, KortexFrame, SubError, encode_frame
from nbs_edge.sims.kortex_server import TwinFaults
from tests.drivers.driver_test_utils import wait_until
from tests.kinova.conftest import PASSWORD, USER, run, twin_and_client


def test_an_expired_cyclic_session_is_reopened_and_feedback_resumes(kin):
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            events: list[CyclicEvent] = []
            client.on_cyclic_event(events.append)
            udp = client.udp
            old_session = udp.session_id
            udp.start_cyclic(200.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 20, 5, "first feedback")
            assert twin.expire_cyclic_sessions() == 1
            await wait_until(lambda: [e.kind for e in events] == ["session_lost", "session_reopened"], 5,
                             "lost then re-opened")
            before = udp.stats.received
            await wait_until(lambda: udp.stats.received >= before + 20, 5, "feedback after the re-open")
            assert udp.stats.invalid_session_replies >= 1 and udp.stats.reopens == 1
            assert udp.session_id not in (0, old_session) and client.cyclic_failure is None
            assert events[0].data["session_id"] == old_session and "INVALID_SESSION" in events[0].message
            assert events[1].data["attempts"] == 1 and events[1].data["outage_s"] < 1.0
            udp.stop_cyclic()

    run(scenario())


def test_repeated_session_timeouts_keep_feedback_flowing(kin):
    """Sessions that expire every 0.3 s (a short controller timeout): feedback keeps coming, each loss is
    reported, and the gaps stay short."""
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            events: list[CyclicEvent] = []
            client.on_cyclic_event(events.append)
            udp = client.udp
            udp.start_cyclic(200.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 10, 5, "first feedback")
            twin.faults.udp_session_lifetime_s = 0.3
            await wait_until(lambda: udp.stats.reopens >= 3, 10, "three re-opens")
            twin.faults.udp_session_lifetime_s = None
            before = udp.stats.received
            await wait_until(lambda: udp.stats.received >= before + 20, 5, "feedback after them")
            kinds = [e.kind for e in events]
            assert "session_failed" not in kinds and kinds.count("session_lost") == kinds.count("session_reopened")
            assert max(e.data["outage_s"] for e in events if e.kind == "session_reopened") < 1.0
            udp.stop_cyclic()

    run(scenario())


def test_a_session_that_cannot_reopen_fails_with_a_typed_error_after_backing_off(kin, caplog):
    caplog.set_level(logging.DEBUG)

    async def scenario():
        async with twin_and_client(udp=True, cyclic_reopen_budget_s=1.0) as (twin, client):
            events: list[CyclicEvent] = []
            client.on_cyclic_event(events.append)
            udp = client.udp
            udp.start_cyclic(200.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 10, 5, "first feedback")
            twin.faults.ignore_udp_create_session = True
            attempts_before = twin.udp_create_sessions
            twin.expire_cyclic_sessions()
            await wait_until(lambda: any(e.kind == "session_failed" for e in events), 5, "the failure event")
            failed = events[-1]
            assert isinstance(failed.error, CyclicSessionLost) and client.cyclic_failure is failed.error
            assert "not re-opened within 1.0 s" in str(failed.error)
            attempts = twin.udp_create_sessions - attempts_before
            assert 3 <= attempts <= 8, attempts  # back-off doubling from 50 ms within 1 s, not a flood
            sent = udp.stats.sent
            await asyncio.sleep(0.2)
            assert udp.stats.sent == sent  # the loop stopped: the owner stops the arm and fails

    run(scenario())
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "cyclic session" in text and PASSWORD not in text and USER not in text


def test_silence_without_replies_also_reopens(kin):
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            events: list[CyclicEvent] = []
            client.on_cyclic_event(events.append)
            udp = client.udp
            udp.silence_reopen_s = 0.3
            udp.start_cyclic(200.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 10, 5, "first feedback")
            twin._udp.pause_reading()
            await wait_until(lambda: any(e.kind == "session_lost" for e in events), 5, "the loss")
            assert "no feedback" in events[0].data["reason"]
            twin._udp.resume_reading()
            await wait_until(lambda: udp.stats.reopens == 1, 5, "the re-open")
            udp.stop_cyclic()

    run(scenario())


def test_a_stale_invalid_session_reply_does_not_drop_the_new_session(kin):
    """INVALID_SESSION about a request sent before the current session opened is ignored."""
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            events: list[CyclicEvent] = []
            client.on_cyclic_event(events.append)
            udp = client.udp
            udp.start_cyclic(100.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 5, 5, "first feedback")
            stale = (udp._epoch_mid - 3) & 0xFFFF
            reply = FrameHeader(frame_type=FrameType.RESPONSE, message_id=stale, service_id=3, function_id=3,
                                error_code=1, sub_error_code=SubError.INVALID_SESSION)
            udp._on_datagram(encode_frame(KortexFrame(reply)))
            await asyncio.sleep(0.1)
            assert events == [] and udp.stats.invalid_session_replies == 1
            udp.stop_cyclic()

    run(scenario())


@pytest.mark.parametrize("lifetime", [None, 0.2])
def test_twin_fault_switches(kin, lifetime):
    """The twin's cyclic faults themselves: expiry after a lifetime, unanswered CreateSession."""
    async def scenario():
        async with twin_and_client(udp=True, faults=TwinFaults(udp_session_lifetime_s=lifetime)) as (twin, client):
            conn = next(iter(twin._udp_conns.values()))
            if lifetime is None:
                assert conn.session is not None and twin.expire_cyclic_sessions() == 1 and conn.session is None
            else:
                await wait_until(lambda: conn.session is None, 2, "the injected expiry")

    run(scenario())
