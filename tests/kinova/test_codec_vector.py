"""The KORTEX.md test vector byte for byte, header bit fields at their limits, the captured twin frame."""

from __future__ import annotations

import pytest

from nbs_edge.drivers.kinova.codec import (
    MAGIC,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    decode_frame,
    encode_frame,
    encode_tcp,
)
from nbs_edge.drivers.kinova.proto import pb

VECTOR = bytes.fromhex(
    "07 78 45 74 52 6f 4b 07 00 00 00 2b"
    "0a 14 0d 00 00 00 11 15 01 00 00 00 1d 01 00 01 10 25 13 00 00 00"
    "12 13 0a 04 75 73 65 72 10 e0 d4 03 1a 04 70 61 73 73 20 d0 0f".replace(" ", ""))


def test_create_session_vector_byte_exact():
    info = pb.CreateSessionInfo(username="user", password="pass", session_inactivity_timeout=60000,
                                connection_inactivity_timeout=2000)
    frame = KortexFrame(FrameHeader.for_uid(FrameType.REQUEST, UID.CreateSession, message_id=1),
                        info.SerializeToString())
    assert encode_tcp(frame) == VECTOR
    assert FrameHeader.for_uid(FrameType.REQUEST, UID.CreateSession, message_id=1,
                               payload_length=19).words() == (0x11000000, 1, 0x10010001, 19)


def test_vector_decodes_to_the_documented_fields():
    assert VECTOR[:8] == MAGIC and int.from_bytes(VECTOR[8:12], "big") == len(VECTOR) - 12
    frame = decode_frame(VECTOR[12:])
    h = frame.header
    assert (h.header_version, h.frame_type, h.device_id, h.error_code, h.sub_error_code) == (1, 1, 0, 0, 0)
    assert (h.session_id, h.message_id, h.service_version, h.service_id, h.function_id) == (0, 1, 1, 1, 1)
    assert h.payload_length == 19 and h.uid == 0x10001
    info = frame.parse(pb.CreateSessionInfo)
    assert (info.username, info.password) == ("user", "pass")
    assert (info.session_inactivity_timeout, info.connection_inactivity_timeout) == (60000, 2000)


def _manual_words(h: FrameHeader) -> tuple[int, int, int, int]:
    """Independent packing by multiplication (no shifts) for the limit checks."""
    fi = h.header_version * 2**28 + h.frame_type * 2**24 + h.device_id * 2**16 + h.error_code * 2**12 + h.sub_error_code
    mi = h.session_id * 2**16 + h.message_id
    si = h.service_version * 2**28 + h.service_id * 2**16 + h.function_id
    return fi, mi, si, h.payload_length


@pytest.mark.parametrize("fields", [
    dict(message_id=0, session_id=0, sub_error_code=0, device_id=0),
    dict(message_id=0xFFFF, session_id=0xFFFF, sub_error_code=4095, device_id=255, error_code=15),
    dict(message_id=0xFFFF, session_id=1, sub_error_code=4095, error_code=4, service_id=0xFFF, function_id=0xFFFF),
    dict(message_id=1, session_id=0xFFFF, payload_length=(1 << 24) - 1, frame_type=15),
])
def test_bit_fields_at_their_limits(fields):
    h = FrameHeader(**{"frame_type": 3, **fields})
    words = h.words()
    assert words == _manual_words(h)
    assert FrameHeader.from_words(*words) == h
    # through the protobuf Frame: fixed32 little-endian
    back = decode_frame(encode_frame(KortexFrame(FrameHeader(**{**h.__dict__, "payload_length": 0}))),
                        check_uid=False)
    assert back.header == FrameHeader(**{**h.__dict__, "payload_length": 0})
    raw = encode_frame(KortexFrame(FrameHeader(**{**h.__dict__, "payload_length": 0})))
    if words[0]:
        assert b"\x0d" + words[0].to_bytes(4, "little") in raw


@pytest.mark.parametrize("field,value", [("message_id", 0x10000), ("sub_error_code", 4096), ("session_id", -1),
                                         ("device_id", 256), ("service_id", 0x1000)])
def test_overflowing_fields_are_rejected(field, value):
    with pytest.raises(ValueError, match="does not fit"):
        FrameHeader(**{"frame_type": 1, field: value}).words()
