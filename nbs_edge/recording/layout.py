"""Where the messages of an MCAP file are: from its summary (finished, indexed file) or by a linear scan.

Any valid MCAP is handled: chunked or not, with or without message indexes, with or without a
summary section (valid, not truncated). The summary is trusted only when it is intact (its CRC) and
complete (statistics, an index entry for every chunk, metadata and attachment, every channel and
schema); otherwise the data section is scanned (:mod:`.scan`), which also finds what a truncated,
unfinished or damaged file still holds.

Damage found on the way (a chunk failing its CRC, unreadable bytes) is listed in
``Layout.damage`` with the messages it cost where the file's message indexes say so.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream

from nbs_edge.errors import DataError

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
FOOTER_RECORD = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
MAX_RECORD_BYTES = 1 << 32


@dataclass(frozen=True)
class ChunkRef:
    """A readable chunk record: file offset of its opcode byte, total length, time range."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None = None  # None: unknown (no message index)
    index_offset: int = 0  # where its message index records start (0: none)
    index_length: int = 0
    from_index: bool = False  # from the summary's chunk index (its times are the chunk header's)


@dataclass(frozen=True)
class LooseRef:
    """A message record outside any chunk (unchunked files)."""

    offset: int
    length: int
    log_time: int
    channel_id: int


@dataclass
class Damage:
    """Bytes that did not read back: a chunk failing its CRC / not decoding, or unparseable records."""

    offset: int
    length: int
    what: str
    lost_by_channel: dict[int, int] | None = None  # messages it held, from message indexes (None: unknown)

    @property
    def lost_messages(self) -> int | None:
        return None if self.lost_by_channel is None else sum(self.lost_by_channel.values())


@dataclass
class Layout:
    path: Path
    size: int
    complete: bool  # a finished file: the data section ends (DataEnd) and a valid footer and magic follow
    indexed: bool = False  # read through its summary
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[LooseRef] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    start_ns: int = 0
    end_ns: int = 0
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    valid_until: int = 0  # offset where the readable data ends
    stop_reason: str = ""
    damage: list[Damage] = field(default_factory=list)
    data_section_ended: bool = False  # DataEnd reached: nothing of the data section is missing at the end

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def corrupt_chunks(self) -> list[int]:
        """Offsets of the damaged regions (a corrupt chunk each, usually)."""
        return [d.offset for d in self.damage]

    @property
    def lost_messages(self) -> int | None:
        """Messages known lost to damage; None when some damage cannot be counted."""
        counts = [d.lost_messages for d in self.damage]
        return None if None in counts else sum(c for c in counts if c is not None)

    @property
    def tail_lost(self) -> bool:
        """The file stops inside or before the end of its data section: messages after it are missing."""
        return not self.complete and not self.data_section_ended

    def add_damage(self, damage: Damage) -> None:
        if any(d.offset == damage.offset for d in self.damage):
            return
        self.damage.append(damage)
        self.damage.sort(key=lambda d: d.offset)
        for cid, n in (damage.lost_by_channel or {}).items():
            if cid in self.counts:  # the summary counted them; they are not readable
                self.counts[cid] = max(0, self.counts[cid] - n)


def open_layout(path: Path, f: IO[bytes], skip_corrupt: bool = False) -> Layout:
    """The summary-based layout of an intact finished file, else the scanned layout."""
    from nbs_edge.recording.scan import scan

    size = f.seek(0, io.SEEK_END)
    f.seek(0)
    if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
        raise DataError(f"{path}: not an MCAP file (bad magic at offset 0)")
    layout = _from_summary(path, f, size)
    if layout is not None:
        return layout
    return scan(path, f, size, skip_corrupt)


def read_footer(f: IO[bytes], size: int) -> Footer | None:
    """The footer record before the closing magic, or None if the file does not end with one."""
    if size < 2 * len(MAGIC) + FOOTER_RECORD:
        return None
    f.seek(size - len(MAGIC) - FOOTER_RECORD)
    tail = f.read(FOOTER_RECORD + len(MAGIC))
    if tail[-len(MAGIC):] != MAGIC or tail[0] != Opcode.FOOTER or struct.unpack("<Q", tail[1:9])[0] != 20:
        return None
    start, offset_start, crc = struct.unpack("<QQI", tail[9:FOOTER_RECORD])
    return Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc)


def _from_summary(path: Path, f: IO[bytes], size: int) -> Layout | None:
    """Layout from an intact, complete summary; None when there is none or it cannot be trusted."""
    footer = read_footer(f, size)
    data_end = size - len(MAGIC) - FOOTER_RECORD
    if footer is None or not len(MAGIC) < footer.summary_start <= data_end:
        return None
    if footer.summary_crc:
        f.seek(footer.summary_start)
        covered = f.read(size - len(MAGIC) - 4 - footer.summary_start)
        if zlib.crc32(covered) != footer.summary_crc:
            return None
    try:
        f.seek(0)
        reader = SeekingReader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        if len(summary.chunk_indexes) != stats.chunk_count or (stats.message_count and not stats.chunk_count):
            return None  # chunks without an index, or messages outside chunks: only a scan finds them
        if len(summary.metadata_indexes) != stats.metadata_count or \
                len(summary.attachment_indexes) != stats.attachment_count:
            return None
        if not set(stats.channel_message_counts) <= set(summary.channels):
            return None
        if any(ch.schema_id and ch.schema_id not in summary.schemas for ch in summary.channels.values()):
            return None
        metadata = list(reader.iter_metadata())
        attachments = list(reader.iter_attachments())
    except Exception:  # noqa: BLE001 - a broken summary: scan the data section instead
        return None
    chunks = []
    for ci in summary.chunk_indexes:
        if ci.chunk_start_offset + ci.chunk_length > footer.summary_start:
            return None
        index_offset = min(ci.message_index_offsets.values()) if ci.message_index_offsets else 0
        chunks.append(ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time, ci.message_end_time,
                               frozenset(ci.message_index_offsets) if ci.message_index_offsets else None,
                               index_offset, ci.message_index_length if index_offset else 0, True))
    return Layout(path, size, True, True, dict(summary.schemas), dict(summary.channels), chunks, [],
                  dict(stats.channel_message_counts), stats.message_start_time, stats.message_end_time,
                  metadata, attachments, size, "finished", data_section_ended=True)


def parse_chunk(path: Path, offset: int, body: bytes, ref: ChunkRef | None = None) -> list[Schema | Channel | Message]:
    """Records inside a chunk body; DataError (with the offset) when it does not decode, fails its CRC, its
    uncompressed size or time range does not match its content, or (``ref``: from an index) its header
    does not match the index entry."""
    where = f"{path}: corrupt chunk at offset {offset}"
    try:
        outer = ReadDataStream(io.BytesIO(body))
        chunk = Chunk.read(outer)
        if outer.count != len(body):
            raise ValueError(f"its length field says {len(body)} bytes, its content {outer.count}")
        if ref is not None and (chunk.message_start_time, chunk.message_end_time) != (ref.start_ns, ref.end_ns):
            raise ValueError("its header does not match the chunk index")
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
        if n != chunk.uncompressed_size:
            raise ValueError(f"{n} bytes uncompressed, header says {chunk.uncompressed_size}")
        records: list[Schema | Channel | Message] = []
        while stream.count < n:
            opcode, length = stream.read1(), stream.read8()
            start = stream.count
            if opcode == Opcode.MESSAGE:
                m = Message.read(stream, length)
                if not chunk.message_start_time <= m.log_time <= chunk.message_end_time:
                    raise ValueError(f"message log time {m.log_time} outside the chunk's time range")
                records.append(m)
            elif opcode == Opcode.CHANNEL:
                records.append(Channel.read(stream))
            elif opcode == Opcode.SCHEMA:
                records.append(Schema.read(stream))
            else:
                stream.read(length)
            if stream.count != start + length:
                raise ValueError(f"record (opcode 0x{opcode:02x}) length mismatch")
        return records
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001 - zstd, lz4, CRC, struct errors all mean a corrupt chunk
        raise DataError(f"{where}: {type(exc).__name__}: {exc}") from None


def read_chunk(path: Path, f: IO[bytes], ref: ChunkRef) -> list[Message]:
    f.seek(ref.offset)
    record = f.read(ref.length)
    if len(record) != ref.length:
        raise DataError(f"{path}: corrupt chunk at offset {ref.offset}: the file ends inside it")
    # the opcode byte is not checked (a scan may have found it damaged); an index entry's times are
    return [r for r in parse_chunk(path, ref.offset, record[9:], ref if ref.from_index else None)
            if isinstance(r, Message)]


def read_loose(path: Path, f: IO[bytes], ref: LooseRef) -> Message:
    f.seek(ref.offset + 9)
    body = f.read(ref.length - 9)
    try:
        return Message.read(ReadDataStream(io.BytesIO(body)), len(body))
    except Exception as exc:  # noqa: BLE001
        raise DataError(f"{path}: corrupt message record at offset {ref.offset}: {exc}") from None


def index_counts(data: bytes) -> dict[int, int] | None:
    """Messages per channel listed by consecutive MessageIndex records; None if they do not parse."""
    counts: dict[int, int] = {}
    pos = 0
    try:
        while pos + 9 <= len(data):
            opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
            if opcode != Opcode.MESSAGE_INDEX or pos + 9 + length > len(data):
                return None
            idx = MessageIndex.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
            counts[idx.channel_id] = counts.get(idx.channel_id, 0) + len(idx.records)
            pos += 9 + length
    except Exception:  # noqa: BLE001
        return None
    return counts if pos == len(data) else None


def chunk_index_counts(f: IO[bytes], ref: ChunkRef) -> dict[int, int] | None:
    """Messages per channel of a chunk, from its message index records (None: no index, or unreadable)."""
    if not ref.index_offset or not ref.index_length:
        return None
    f.seek(ref.index_offset)
    return index_counts(f.read(ref.index_length))
