"""The safety box line codec: framing, checksum, strict parsing, bounded line buffer."""

from __future__ import annotations

import contextlib
import random

import pytest

from nbs_edge.drivers.safety_serial import (
    MAX_LINE_BYTES,
    BoxMessage,
    LineSplitter,
    checksum,
    encode_line,
    encode_message,
    parse_line,
)
from nbs_edge.hal.errors import ProtocolError


def test_checksum_is_xor_of_body_bytes():
    body = b"HB 7"
    want = 0
    for b in body:
        want ^= b
    assert checksum(body) == want == 0x1D
    assert encode_line("HB 7") == b"HB 7*1D\n"


@pytest.mark.parametrize("msg", [BoxMessage("HB", 0), BoxMessage("HB", 2**31 - 1), BoxMessage("ESTOP", True),
                                 BoxMessage("ESTOP", False), BoxMessage("BTN", "capture"),
                                 BoxMessage("BTN", "Foot_pedal-2")])
def test_round_trip(msg):
    line = encode_message(msg)
    assert line.endswith(b"\n") and len(line) <= MAX_LINE_BYTES
    assert parse_line(line) == msg
    assert parse_line(line.replace(b"\n", b"\r\n")) == msg


@pytest.mark.parametrize("line, what", [
    (b"HB 7*1E\n", "checksum mismatch"),
    (b"HB 7\n", "checksum"),
    (b"HB 7*1d\n", "checksum"),
    (b"HB 007*" + b"%02X" % checksum(b"HB 007") + b"\n", "sequence"),
    (b"HB -1*" + b"%02X" % checksum(b"HB -1") + b"\n", "sequence"),
    (b"HB 2147483648*" + b"%02X" % checksum(b"HB 2147483648") + b"\n", "sequence"),
    (b"ESTOP 2*" + b"%02X" % checksum(b"ESTOP 2") + b"\n", "0 or 1"),
    (b"BTN a b*" + b"%02X" % checksum(b"BTN a b") + b"\n", "VERB ARG"),
    (b"BTN " + b"x" * 17 + b"*" + b"%02X" % checksum(b"BTN " + b"x" * 17) + b"\n", "button name"),
    (b"FOO 1*" + b"%02X" % checksum(b"FOO 1") + b"\n", "unknown verb"),
    (b"HB \xff7*00\n", "not ASCII"),
    (b"HB\t7*00\n", "control"),
])
def test_malformed_lines_are_protocol_errors(line, what):
    with pytest.raises(ProtocolError, match=what):
        parse_line(line)


def test_splitter_reassembles_fragments_and_drops_overlong_lines():
    sp = LineSplitter()
    data = encode_line("HB 1") + encode_line("ESTOP 1") + b"x" * 200 + b"\n" + encode_line("BTN go")
    out: list = []
    for i in range(0, len(data), 7):  # arbitrary fragmentation
        out += sp.feed(data[i:i + 7])
    errors = [o for o in out if isinstance(o, ProtocolError)]
    lines = [o for o in out if isinstance(o, bytes)]
    assert [parse_line(x) for x in lines] == [BoxMessage("HB", 1), BoxMessage("ESTOP", True), BoxMessage("BTN", "go")]
    assert len(errors) == 1
    assert len(sp._buf) <= MAX_LINE_BYTES


def test_random_garbage_never_raises_anything_but_protocol_error():
    rng = random.Random(8)
    sp = LineSplitter()
    good = [encode_line(f"HB {i}") for i in range(50)]
    for _ in range(3000):
        if rng.random() < 0.3:
            chunk = bytearray(rng.choice(good))
            if chunk and rng.random() < 0.5:
                chunk[rng.randrange(len(chunk))] = rng.randrange(256)
        else:
            chunk = bytearray(rng.randbytes(rng.randrange(1, 40)))
        for item in sp.feed(bytes(chunk)):
            if isinstance(item, bytes):
                with contextlib.suppress(ProtocolError):
                    parse_line(item)
        assert len(sp._buf) <= MAX_LINE_BYTES
