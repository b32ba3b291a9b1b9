"""Where the messages of an MCAP file are: from its summary (finished file) or by scanning (truncated).

The scan walks the data section record by record and keeps every *complete* chunk. It stops at
the first incomplete record, at a zero-filled tail (what a power cut can leave) or at a torn last
chunk; anything else that does not parse is corruption and raises :class:`DataError` with the offset.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from nbs_edge.errors import DataError

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
MAX_RECORD_BYTES = 1 << 32
_LAST_PUBLIC_OPCODE = 0x0F
_FIRST_PRIVATE_OPCODE = 0x80


@dataclass(frozen=True)
class ChunkRef:
    """A complete chunk record: file offset of its opcode byte, total length, time range."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None = None  # None: unknown (no message index)


@dataclass
class Layout:
    path: Path
    size: int
    complete: bool  # finished file read through its summary
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[Message] = field(default_factory=list)  # messages written outside chunks
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    start_ns: int = 0
    end_ns: int = 0
    metadata: list[Metadata] = field(default_factory=list)
    valid_until: int = 0  # offset where the readable data ends
    stop_reason: str = ""
    corrupt_chunks: list[int] = field(default_factory=list)  # offsets skipped with skip_corrupt

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def open_layout(path: Path, f: IO[bytes], skip_corrupt: bool = False) -> Layout:
    """Summary-based layout for a finished file, else the scanned layout of its complete chunks."""
    size = f.seek(0, io.SEEK_END)
    f.seek(0)
    if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
        raise DataError(f"{path}: not an MCAP file (bad magic at offset 0)")
    if size >= 2 * len(MAGIC) + 29:
        f.seek(size - len(MAGIC))
        if f.read(len(MAGIC)) == MAGIC:
            layout = _from_summary(path, f, size)
            if layout is not None:
                return layout
    return scan(path, f, size, skip_corrupt)


def _from_summary(path: Path, f: IO[bytes], size: int) -> Layout | None:
    try:
        f.seek(0)
        reader = SeekingReader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        metadata = list(reader.iter_metadata())
    except Exception:  # noqa: BLE001 - a broken summary: fall back to scanning the data section
        return None
    stats = summary.statistics
    chunks = [ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time, ci.message_end_time,
                       frozenset(ci.message_index_offsets) if ci.message_index_offsets else None)
              for ci in summary.chunk_indexes]
    if any(c.offset + c.length > size for c in chunks):
        return None
    return Layout(path, size, True, dict(summary.schemas), dict(summary.channels), chunks, [],
                  dict(stats.channel_message_counts), stats.message_start_time, stats.message_end_time,
                  metadata, size, "finished")


def _zero_tail(f: IO[bytes], start: int, size: int) -> bool:
    f.seek(start)
    remaining = size - start
    while remaining > 0:
        block = f.read(min(remaining, 1 << 20))
        if not block or block.count(0) != len(block):
            return False
        remaining -= len(block)
    return True


def parse_chunk(path: Path, offset: int, body: bytes) -> list[Schema | Channel | Message]:
    """Records inside a chunk body; DataError (with the offset) when it does not decode or fails its CRC."""
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        return [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Schema | Channel | Message)]
    except Exception as exc:  # noqa: BLE001 - zstd, CRC, struct errors all mean a corrupt chunk
        raise DataError(f"{path}: corrupt chunk at offset {offset}: {type(exc).__name__}: {exc}") from None


def read_chunk(path: Path, f: IO[bytes], ref: ChunkRef) -> list[Message]:
    f.seek(ref.offset)
    record = f.read(ref.length)
    if len(record) != ref.length or record[0] != Opcode.CHUNK:
        raise DataError(f"{path}: no chunk record at offset {ref.offset}")
    return [r for r in parse_chunk(path, ref.offset, record[9:]) if isinstance(r, Message)]


def _add_records(layout: Layout, records: list) -> set[int]:
    channel_ids: set[int] = set()
    for r in records:
        if isinstance(r, Schema):
            layout.schemas[r.id] = r
        elif isinstance(r, Channel):
            layout.channels[r.id] = r
        elif isinstance(r, Message):
            channel_ids.add(r.channel_id)
            layout.counts[r.channel_id] = layout.counts.get(r.channel_id, 0) + 1
            if layout.message_count == 1:
                layout.start_ns = layout.end_ns = r.log_time
            layout.start_ns = min(layout.start_ns, r.log_time)
            layout.end_ns = max(layout.end_ns, r.log_time)
    return channel_ids


def scan(path: Path, f: IO[bytes], size: int, skip_corrupt: bool = False) -> Layout:
    """Walk the data section and keep every complete chunk (see module docstring)."""
    layout = Layout(path, size, False)
    pos = len(MAGIC)
    while True:
        f.seek(pos)
        header = f.read(9)
        if len(header) < 9:
            layout.stop_reason = "end of file" if not header else f"incomplete record header at offset {pos}"
            break
        opcode, length = header[0], struct.unpack("<Q", header[1:])[0]
        if opcode == 0 and _zero_tail(f, pos, size):
            layout.stop_reason = f"zero-filled tail from offset {pos}"
            break
        if opcode == 0 or _LAST_PUBLIC_OPCODE < opcode < _FIRST_PRIVATE_OPCODE:
            raise DataError(f"{path}: invalid record opcode 0x{opcode:02x} at offset {pos}")
        if length > MAX_RECORD_BYTES:
            raise DataError(f"{path}: implausible record length {length} at offset {pos}")
        end = pos + 9 + length
        if end > size:
            layout.stop_reason = f"incomplete record (opcode 0x{opcode:02x}) at offset {pos}"
            break
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            layout.stop_reason = "end of data section"
            break
        f.seek(pos + 9)
        body = f.read(length) if opcode in _PARSED else b""
        if opcode == Opcode.CHUNK:
            try:
                records = parse_chunk(path, pos, body)
            except DataError:
                if end == size or _zero_tail(f, end, size):
                    layout.stop_reason = f"torn last chunk at offset {pos}"
                    break
                if not skip_corrupt:
                    raise
                layout.corrupt_chunks.append(pos)
                pos = end
                continue
            times = [r.log_time for r in records if isinstance(r, Message)]
            channel_ids = _add_records(layout, records)
            if times:
                layout.chunks.append(ChunkRef(pos, end - pos, min(times), max(times), frozenset(channel_ids)))
        elif opcode in _PARSED:
            try:
                record = _PARSED[opcode](ReadDataStream(io.BytesIO(body)), length)
            except Exception as exc:  # noqa: BLE001
                raise DataError(f"{path}: corrupt record (opcode 0x{opcode:02x}) at offset {pos}: {exc}") from None
            if isinstance(record, Metadata):
                layout.metadata.append(record)
            else:
                _add_records(layout, [record])
                if isinstance(record, Message):
                    layout.loose.append(record)
        pos = end
        layout.valid_until = pos
    layout.valid_until = max(layout.valid_until, len(MAGIC))
    return layout


_PARSED = {
    Opcode.CHUNK: None,
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: Message.read,
    Opcode.METADATA: lambda s, n: Metadata.read(s),
}
