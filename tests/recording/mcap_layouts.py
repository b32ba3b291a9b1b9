"""Files written by the reference ``mcap`` writer in each of its layouts, and what the ``mcap`` library reads.

Nothing here uses nbs-edge's reader: these are the independent references the recording tests compare with.
"""

from __future__ import annotations

import io
import struct
from collections import Counter
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

_NO_SUMMARY = dict(use_statistics=False, index_types=IndexType.NONE, use_summary_offsets=False,
                   repeat_channels=False, repeat_schemas=False)
LAYOUTS: dict[str, dict] = {
    "default": {},
    "unchunked": dict(use_chunking=False),
    "no_message_index": dict(index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA),
    "no_indexes": dict(index_types=IndexType.NONE),
    "no_statistics": dict(use_statistics=False),
    "no_repeated_channels": dict(repeat_channels=False, repeat_schemas=False),
    "no_summary": _NO_SUMMARY,
    "unchunked_no_summary": dict(use_chunking=False, **_NO_SUMMARY),
    "uncompressed": dict(compression=CompressionType.NONE),
    "lz4": dict(compression=CompressionType.LZ4),
    "no_crcs": dict(enable_crcs=False),
}

Key = tuple[str, int, int, int, bytes]  # topic, log time, publish time, sequence, data


def write_reference(path: Path, layout: str, n: int = 240, seed: int = 0, chunk_size: int = 3000) -> None:
    """Three channels (two schemas, one schemaless), messages of varied size, some out of log-time order,
    one metadata record and one attachment."""
    rng = np.random.default_rng(seed)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, **LAYOUTS[layout])
        w.start(profile="test", library="reference")
        s1 = w.register_schema("demo.A", "jsonschema", b'{"type": "object"}')
        s2 = w.register_schema("demo.B", "protobuf", bytes(rng.integers(0, 256, 40, dtype=np.uint8)))
        chans = [w.register_channel("/a", "json", s1), w.register_channel("/b", "protobuf", s2),
                 w.register_channel("/raw", "cbor", 0, {"note": "schemaless"})]
        for i in range(n):
            t = 1_000_000 * i + int(rng.integers(0, 3_000_000))  # interleaved: not monotonic
            data = bytes(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8))
            w.add_message(chans[i % 3], log_time=t, data=data, publish_time=t + 7, sequence=i)
            if i == n // 2:
                w.add_metadata("run", {"operator": "test", "i": str(i)})
                w.add_attachment(5, 6, "calib.json", "application/json", b'{"fx": 1}')
        w.finish()


def library_messages(path: Path) -> Counter[Key]:
    """Every message of a valid file, as the ``mcap`` library reads it: through the index where it can (its
    indexed reader needs the channels repeated in the summary), else linearly."""
    with open(path, "rb") as f:
        try:
            return Counter((ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                           for _, ch, m in make_reader(f).iter_messages(log_time_order=False))
        except KeyError:
            f.seek(0)
            return Counter((ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                           for _, ch, m in NonSeekingReader(f).iter_messages())


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level record of an *undamaged* file (MCAP framing only)."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


def channel_topics(data: bytes) -> dict[int, str]:
    topics: dict[int, str] = {}
    for rec in StreamReader(io.BytesIO(data)).records:
        if getattr(rec, "topic", None) is not None:
            topics[rec.id] = rec.topic
        if isinstance(rec, Chunk):
            for r in breakup_chunk(rec):
                if getattr(r, "topic", None) is not None:
                    topics[r.id] = r.topic
    return topics


def units(data: bytes) -> list[tuple[int, int, list[Key]]]:
    """(start, end, messages) of each chunk, or of each message record outside chunks, of an undamaged file."""
    topics = channel_topics(data)
    out = []
    for opcode, start, end in records(data):
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start + 9:end])))
            msgs = [m for m in breakup_chunk(chunk) if isinstance(m, Message)]
        elif opcode == Opcode.MESSAGE:
            msgs = [Message.read(ReadDataStream(io.BytesIO(data[start + 9:end])), end - start - 9)]
        else:
            continue
        out.append((start, end, [(topics[m.channel_id], m.log_time, m.publish_time, m.sequence, m.data)
                                 for m in msgs]))
    return out


def readable_chunks(damaged: bytes, pristine_units: list[tuple[int, int, list[Key]]]) -> Counter[Key]:
    """Messages of the chunks the ``mcap`` library still decodes (CRC checked) from the damaged bytes at the
    undamaged file's chunk offsets: what an index-guided reader that skips bad chunks gets."""
    out: Counter[Key] = Counter()
    for start, end, msgs in pristine_units:
        if damaged[start] != Opcode.CHUNK:
            continue
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(damaged[start + 9:end])))
            got = [m for m in breakup_chunk(chunk, validate_crc=True) if isinstance(m, Message)]
        except Exception:  # noqa: BLE001 - the library cannot read this chunk
            continue
        if [(m.log_time, m.sequence, m.data) for m in got] == [(k[1], k[3], k[4]) for k in msgs]:
            out.update(msgs)
    return out
