"""Fuzz: >= 10,000 random and mutated inputs to the decoder raise nothing but ProtocolError."""

from __future__ import annotations

import contextlib
import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nbs_edge.drivers.kinova.codec import (
    FUNCTIONS,
    PREFIX_LEN,
    FrameHeader,
    KortexFrame,
    TcpDeframer,
    decode_frame,
    encode_tcp,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ProtocolError

CAP = 4096
_UIDS = sorted(FUNCTIONS)


def _valid_record(rng: random.Random) -> bytes:
    uid = rng.choice(_UIDS)
    payload = pb.JointAngles(joint_angles=[pb.JointAngle(joint_identifier=i, value=rng.uniform(0, 360))
                                           for i in range(rng.randint(0, 7))]).SerializeToString()
    h = FrameHeader.for_uid(rng.choice([1, 3, 5]), uid, message_id=rng.randint(0, 0xFFFF),
                            session_id=rng.randint(0, 0xFFFF), sub_error_code=rng.randint(0, 4095))
    return encode_tcp(KortexFrame(h, payload))


def _mutate(rng: random.Random, data: bytearray) -> bytes:
    for _ in range(rng.randint(1, 6)):
        op = rng.randrange(4)
        if op == 0 and data:  # flip a byte
            data[rng.randrange(len(data))] = rng.randrange(256)
        elif op == 1:  # insert random bytes
            pos = rng.randint(0, len(data))
            data[pos:pos] = rng.randbytes(rng.randint(1, 8))
        elif op == 2 and data:  # delete a span
            pos = rng.randrange(len(data))
            del data[pos: pos + rng.randint(1, 8)]
        else:  # truncate
            del data[rng.randint(0, len(data)):]
    return bytes(data)


def _decode_all(stream: bytes, chunk: int) -> int:
    """Feed in chunks and decode every record; returns the number of ProtocolErrors seen."""
    d = TcpDeframer(max_frame=CAP)
    errors = 0
    for i in range(0, len(stream), chunk):
        for item in d.feed(stream[i:i + chunk]):
            assert d.buffered <= CAP + PREFIX_LEN
            if isinstance(item, ProtocolError):
                errors += 1
                continue
            try:
                frame = decode_frame(item)
                fn = FUNCTIONS.get(frame.header.uid)
                if fn is not None:
                    frame.parse(fn.response)
            except ProtocolError:
                errors += 1
    try:
        d.eof()
    except ProtocolError:
        errors += 1
    return errors


def test_ten_thousand_mutated_streams():
    rng = random.Random(1234)
    total_errors = 0
    for _ in range(10_000):
        records = [_valid_record(rng) for _ in range(rng.randint(1, 3))]
        stream = _mutate(rng, bytearray(b"".join(records)))
        total_errors += _decode_all(stream, rng.choice([1, 7, 64, 4096]))
    assert total_errors > 1000  # the mutations did reach the error paths


def test_raw_frames_to_decode_frame():
    rng = random.Random(99)
    for _ in range(5_000):
        data = rng.randbytes(rng.randint(0, 64)) if rng.random() < 0.5 else _mutate(
            rng, bytearray(_valid_record(rng)[PREFIX_LEN:]))
        with contextlib.suppress(ProtocolError):
            decode_frame(data)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300), st.integers(min_value=1, max_value=64))
def test_hypothesis_random_streams(data, chunk):
    _decode_all(data, chunk)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(min_value=0, max_value=2 * CAP), st.binary(max_size=400), st.integers(min_value=1, max_value=64))
def test_hypothesis_streams_behind_a_valid_prefix(length, body, chunk):
    from nbs_edge.drivers.kinova.codec import MAGIC

    _decode_all(MAGIC + length.to_bytes(4, "big") + body, chunk)
