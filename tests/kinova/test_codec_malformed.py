"""Malformed bytes: typed KortexProtocolError, resynchronisation on the magic, bounded buffers, never a hang."""

from __future__ import annotations

import struct

import pytest

from nbs_edge.drivers.kinova.codec import (
    MAGIC,
    PREFIX_LEN,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexProtocolError,
    SubError,
    TcpDeframer,
    decode_frame,
    encode_frame,
    encode_tcp,
    tcp_record,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ProtocolError


def _req(uid=UID.GetArmState, mid=7, payload=b"", **kw) -> KortexFrame:
    return KortexFrame(FrameHeader.for_uid(FrameType.REQUEST, uid, message_id=mid, **kw), payload)


def test_bad_magic_is_reported_and_the_next_record_still_decodes():
    good = encode_tcp(_req(mid=42))
    d = TcpDeframer()
    out = d.feed(b"garbage bytes \x07xE" + good)
    errors = [o for o in out if isinstance(o, KortexProtocolError)]
    frames = [o for o in out if isinstance(o, bytes)]
    assert len(errors) >= 1 and "bad Kortex magic" in str(errors[0])
    assert len(frames) == 1 and decode_frame(frames[0]).header.message_id == 42
    assert d.buffered == 0


def test_magic_split_across_reads_is_kept():
    good = encode_tcp(_req(mid=3))
    d = TcpDeframer()
    assert d.feed(b"zz" + good[:5]) and d.buffered == 5  # one error for "zz", partial magic kept
    assert [decode_frame(f).header.message_id for f in d.feed(good[5:])] == [3]


def test_length_over_the_cap_is_skipped_without_buffering_it():
    cap = 1024
    d = TcpDeframer(max_frame=cap)
    big = MAGIC + struct.pack(">I", 50_000)
    out = d.feed(big + b"\x00" * 3000)
    assert len(out) == 1 and isinstance(out[0], KortexProtocolError) and "cap" in str(out[0])
    assert d.buffered <= cap + PREFIX_LEN
    # the rest of the over-long record is discarded as it arrives, then framing resumes
    out = d.feed(b"\x00" * (50_000 - 3000) + encode_tcp(_req(mid=9)))
    assert [decode_frame(f).header.message_id for f in out if isinstance(f, bytes)] == [9]
    assert d.buffered == 0


def test_huge_length_prefix_never_grows_the_buffer():
    d = TcpDeframer(max_frame=4096)
    d.feed(MAGIC + struct.pack(">I", 0xFFFFFFFF))
    for _ in range(100):
        d.feed(b"\xaa" * 10_000)
        assert d.buffered <= 4096 + PREFIX_LEN


def test_truncated_payload_then_eof_raises():
    rec = encode_tcp(_req())
    d = TcpDeframer()
    assert d.feed(rec[:-3]) == []
    with pytest.raises(ProtocolError, match="truncated"):
        d.eof()
    d.eof()  # state was reset: a second call is clean


def test_unknown_function_and_service():
    with pytest.raises(KortexProtocolError) as e:
        decode_frame(encode_frame(_req(uid=0x2FFFF)))
    assert e.value.sub_error == SubError.UNSUPPORTED_METHOD and e.value.header.message_id == 7
    with pytest.raises(KortexProtocolError) as e:
        decode_frame(encode_frame(_req(uid=0x7770001)))
    assert e.value.sub_error == SubError.UNSUPPORTED_SERVICE


def test_wrong_header_version():
    for version in (0, 2, 15):
        with pytest.raises(KortexProtocolError) as e:
            decode_frame(encode_frame(_req(header_version=version)))
        assert e.value.sub_error == SubError.INCOMPATIBLE_HEADER_VERSION


def test_garbage_protobuf_frame_and_payload():
    with pytest.raises(KortexProtocolError) as e:
        decode_frame(b"\xff\xff\xff\xff\x0f")
    assert e.value.sub_error == SubError.FRAME_DECODING_ERR
    with pytest.raises(KortexProtocolError):
        decode_frame(b"")  # no header at all
    frame = decode_frame(encode_frame(_req(uid=UID.CreateSession, payload=b"\x0a\xff\x01")))
    with pytest.raises(KortexProtocolError) as e:
        frame.parse(pb.CreateSessionInfo)
    assert e.value.sub_error == SubError.PAYLOAD_DECODING_ERR


def test_payload_length_mismatch():
    hd = pb.Header(frame_info=0x11000000, message_info=1, service_info=0x10020073, payload_info=5)
    with pytest.raises(KortexProtocolError, match="payloadLength 5"):
        decode_frame(pb.Frame(header=hd, payload=b"abc").SerializeToString())


def test_records_in_one_read_and_byte_by_byte_agree():
    stream = b"".join(encode_tcp(_req(mid=i)) for i in range(1, 6))
    whole = [decode_frame(f).header.message_id for f in TcpDeframer().feed(stream)]
    d = TcpDeframer()
    single = [decode_frame(f).header.message_id for b in stream for f in d.feed(bytes([b]))]
    assert whole == single == [1, 2, 3, 4, 5]
    assert tcp_record(b"") == MAGIC + b"\x00\x00\x00\x00"
