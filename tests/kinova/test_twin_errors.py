"""The twin's error replies per KORTEX.md's verification ideas, and its session rules, from raw bytes."""

from __future__ import annotations

import asyncio

import pytest

from nbs_edge.drivers.kinova.codec import (
    MAGIC,
    UID,
    ErrorCode,
    FrameHeader,
    FrameType,
    KortexFrame,
    SubError,
    encode_frame,
    tcp_record,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.sims.kortex_server import KortexTwinServer
from nbs_edge.sims.kortex_twin_arm import TwinArm
from tests.kinova.conftest import PASSWORD, USER, raw_exchange, request_bytes, run

SESSION = request_bytes(UID.CreateSession, pb.CreateSessionInfo(
    username=USER, password=PASSWORD, session_inactivity_timeout=60000,
    connection_inactivity_timeout=2000).SerializeToString(), message_id=1)


def _error(frame) -> tuple[int, int, int]:
    h = frame.header
    err = frame.parse(pb.Error)
    assert (err.error_code, err.error_sub_code) == (h.error_code, h.sub_error_code)
    return h.message_id, h.error_code, h.sub_error_code


def _raw(header: FrameHeader, payload: bytes = b"") -> bytes:
    """Encode without the codec's validation (e.g. a wrong header version)."""
    return tcp_record(encode_frame(KortexFrame(header, payload)))


CASES = {
    "garbage frame": (tcp_record(b"\xff\xff\xff\xff\x0f"), (0, 1, SubError.FRAME_DECODING_ERR)),
    "garbage payload": (request_bytes(UID.ComputeForwardKinematics, b"\x0a\xff\x01", message_id=5),
                        (5, 1, SubError.PAYLOAD_DECODING_ERR)),
    "unknown function": (request_bytes(0x2FFFF, message_id=6), (6, 1, SubError.UNSUPPORTED_METHOD)),
    "unknown service": (request_bytes(0x7770001, message_id=7), (7, 1, SubError.UNSUPPORTED_SERVICE)),
    "header version 2": (_raw(FrameHeader.for_uid(FrameType.REQUEST, UID.GetArmState, message_id=8,
                                                  header_version=2)), (8, 1, SubError.INCOMPATIBLE_HEADER_VERSION)),
    "notification sent to the server": (_raw(FrameHeader.for_uid(FrameType.NOTIFICATION, UID.GetArmState,
                                                                  message_id=9)), (9, 1, SubError.UNSUPPORTED_FRAME_TYPE)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_error_replies(kin, name):
    data, expected = CASES[name]

    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            frames = await raw_exchange(twin.port, SESSION + data)
            errors = [f for f in frames if f.header.message_id != 1 or f.header.error_code]
            assert len(errors) == 1
            assert errors[0].header.frame_type == FrameType.RESPONSE
            assert _error(errors[0]) == expected

    run(scenario())


def test_calls_before_create_session_and_bad_magic_resync(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            data = request_bytes(UID.GetArmState, message_id=3) + b"junk" + MAGIC[:3] + SESSION + request_bytes(
                UID.GetArmState, message_id=4)
            frames = {f.header.message_id: f for f in await raw_exchange(twin.port, data)}
            assert _error(frames[3]) == (3, ErrorCode.PROTOCOL_SERVER, SubError.INVALID_SESSION)
            assert frames[1].header.error_code == 0 and frames[1].header.session_id != 0
            state = frames[4].parse(pb.ArmStateInformation)
            assert frames[4].header.error_code == 0 and state.active_state == pb.ARMSTATE_SERVOING_READY

    run(scenario())


def test_truncated_record_then_eof_closes_cleanly(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            reader, writer = await asyncio.open_connection("127.0.0.1", twin.port)
            writer.write(SESSION[:-4])
            writer.write_eof()
            assert await asyncio.wait_for(reader.read(), 2.0) == b""  # closed by the twin, no reply
            writer.close()
            # and the twin keeps serving others
            frames = await raw_exchange(twin.port, SESSION)
            assert len(frames) == 1 and frames[0].header.error_code == 0

    run(scenario())


def test_session_inactivity_closes_the_session(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            short = request_bytes(UID.CreateSession, pb.CreateSessionInfo(
                username=USER, password=PASSWORD, session_inactivity_timeout=200,
                connection_inactivity_timeout=100).SerializeToString(), message_id=1)
            reader, writer = await asyncio.open_connection("127.0.0.1", twin.port)
            writer.write(short)
            await asyncio.sleep(0.4)
            writer.write(request_bytes(UID.GetArmState, message_id=2))
            await asyncio.sleep(0.2)
            writer.close()
            data = await reader.read(65536)
            from nbs_edge.drivers.kinova.codec import TcpDeframer, decode_frame

            frames = {decode_frame(f).header.message_id: decode_frame(f) for f in TcpDeframer().feed(data)}
            assert _error(frames[2])[2] == SubError.INVALID_SESSION

    run(scenario())
