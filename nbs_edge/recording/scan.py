"""Linear scan of an MCAP data section: every readable chunk and message, whatever the file's state.

The scan walks the records from the header on. It stops at the end of the data section (DataEnd),
at the end of the file, at a record that runs past the end (a cut file), at a zero-filled tail (what a
power cut can leave) or at a torn last chunk. Anything else that does not read is damage:

- strict (``salvage=False``): a DataError naming the file and the offset;
- salvage: a corrupt chunk is skipped by its length field when a plausible record follows it, else
  the scan resynchronises on the next record that validates (a chunk passing its CRC, a message
  index of consistent length, ...). Every intact chunk is kept; each skipped region becomes a
  :class:`~.layout.Damage`, with the messages it held when message index records follow it.
"""

from __future__ import annotations

import io
import re
import struct
from pathlib import Path
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, MessageIndex, Metadata, Schema

from nbs_edge.errors import DataError
from nbs_edge.recording.layout import (
    MAGIC,
    MAX_RECORD_BYTES,
    ChunkRef,
    Damage,
    Layout,
    LooseRef,
    parse_chunk,
    read_footer,
)

_LAST_PUBLIC_OPCODE = 0x0F
_FIRST_PRIVATE_OPCODE = 0x80
_CHUNK_MIN = 8 + 8 + 8 + 4 + 4 + 8  # start, end, uncompressed size, crc, compression length, records length
_MESSAGE_MIN = 2 + 4 + 8 + 8
# a record header with a length below 4 GiB: opcode 0x01-0x0f, then 4 low bytes and 4 zero high bytes
_CANDIDATE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)
_WINDOW = 8 << 20

_PARSERS = {
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: Message.read,
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.ATTACHMENT: lambda s, n: Attachment.read(s),
    Opcode.MESSAGE_INDEX: lambda s, n: MessageIndex.read(s),
}


# what a data section holds; anything else there is checked for being a chunk with a damaged opcode byte
_EXPECTED = {Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA,
             Opcode.ATTACHMENT, Opcode.DATA_END}


def _valid_opcode(opcode: int) -> bool:
    return 0 < opcode <= _LAST_PUBLIC_OPCODE or opcode >= _FIRST_PRIVATE_OPCODE


class _Scanner:
    def __init__(self, path: Path, f: IO[bytes], size: int, salvage: bool) -> None:
        self.path, self.f, self.size, self.salvage = path, f, size, salvage
        self.layout = Layout(path, size, False)
        self._index_target: ChunkRef | Damage | None = None  # the chunk that message index records describe

    # ------------------------------------------------------------------ reading

    def _read(self, pos: int, n: int) -> bytes:
        self.f.seek(pos)
        return self.f.read(n)

    def _header(self, pos: int) -> tuple[int, int] | None:
        h = self._read(pos, 9)
        return (h[0], struct.unpack("<Q", h[1:])[0]) if len(h) == 9 else None

    def _zero_tail(self, start: int) -> bool:
        self.f.seek(start)
        remaining = self.size - start
        while remaining > 0:
            block = self.f.read(min(remaining, 1 << 20))
            if not block or block.count(0) != len(block):
                return False
            remaining -= len(block)
        return True

    def _plausible(self, pos: int) -> bool:
        """A record could start at ``pos`` (or the file ends there, or only zeros follow)."""
        if pos == self.size:
            return True
        h = self._header(pos)
        if h is None:
            return True  # a cut header at the very end: a truncation, not damage
        opcode, length = h
        if opcode == 0:
            return self._zero_tail(pos)
        return _valid_opcode(opcode) and length <= MAX_RECORD_BYTES

    # ------------------------------------------------------------------ records

    def _accept_chunk(self, pos: int, length: int, records: list) -> None:
        times = [r.log_time for r in records if isinstance(r, Message)]
        channel_ids = self._add(records)
        ref = ChunkRef(pos, length, min(times, default=0), max(times, default=0), frozenset(channel_ids))
        if times:
            self.layout.chunks.append(ref)
        self._index_target = ref

    def _add(self, records: list) -> set[int]:
        layout = self.layout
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

    def _on_index(self, idx: MessageIndex) -> None:
        target = self._index_target
        if isinstance(target, Damage):  # the message indexes of a damaged chunk: what it held
            lost = target.lost_by_channel = target.lost_by_channel or {}
            lost[idx.channel_id] = lost.get(idx.channel_id, 0) + len(idx.records)

    def _damage(self, pos: int, length: int, what: str, counted: bool) -> Damage:
        """Record damage; ``counted``: the message index records that follow (if any) count its loss."""
        d = Damage(pos, length, what)
        self.layout.add_damage(d)
        self._index_target = d if counted else None
        return d

    def _parse(self, opcode: int, body: bytes):
        return _PARSERS[opcode](ReadDataStream(io.BytesIO(body)), len(body))

    def _validates(self, pos: int) -> int | None:
        """End offset of a record at ``pos`` that is self-consistent and followed by a plausible one."""
        h = self._header(pos)
        if h is None:
            return None
        opcode, length = h
        end = pos + 9 + length
        if end > self.size:
            return None
        if opcode == Opcode.CHUNK:
            if length < _CHUNK_MIN:
                return None
            try:
                parse_chunk(self.path, pos, self._read(pos + 9, length))
            except DataError:
                return None
        elif opcode == Opcode.MESSAGE_INDEX:
            body = self._read(pos + 9, min(length, 6))
            if len(body) < 6 or struct.unpack_from("<I", body, 2)[0] + 6 != length or (length - 6) % 16:
                return None
        elif opcode == Opcode.MESSAGE:
            body = self._read(pos + 9, 2)
            if length < _MESSAGE_MIN or struct.unpack("<H", body)[0] not in self.layout.channels:
                return None
        elif opcode == Opcode.DATA_END:
            if length != 4:
                return None
        elif opcode in _PARSERS:
            try:
                self._parse(opcode, self._read(pos + 9, length))
            except Exception:  # noqa: BLE001
                return None
        else:
            return None
        return end if self._plausible(end) else None

    def _find_next(self, start: int) -> int | None:
        """The first offset >= start where a record validates (resynchronisation), or None."""
        pos = start
        while pos < self.size:
            window = self._read(pos, _WINDOW + 8)
            for m in _CANDIDATE.finditer(window):
                cand = pos + m.start()
                if cand >= pos + _WINDOW:
                    break
                if self._validates(cand) is not None:
                    return cand
            pos += _WINDOW
        return None

    def _salvage(self, pos: int, problem: str, skip_to: int | None = None, counted: bool = False) -> int | None:
        """Where the scan resumes after damage at ``pos`` (None: nothing readable after it).

        A chunk whose header (opcode or length field) is the damage is kept whole; else the record is
        skipped by its length field (``skip_to``) when a plausible record follows, else the scan
        resynchronises on the next record that validates. ``counted``: message indexes after it count its loss.
        """
        if (resume := self._chunk_by_content(pos)) is not None:
            return resume
        if skip_to is not None and skip_to <= self.size and self._plausible(skip_to):
            self._damage(pos, skip_to - pos, problem, counted)
            return skip_to
        nxt = self._find_next(pos + 1)
        self._damage(pos, (nxt if nxt is not None else self.size) - pos, problem, False)
        if nxt is None:
            self.layout.stop_reason = f"nothing readable after offset {pos}"
        return nxt

    def _chunk_by_content(self, pos: int) -> int | None:
        """End of a chunk at ``pos`` measured by its inner fields (its length field may be the damage)."""
        head = self._read(pos + 9, _CHUNK_MIN - 8)
        if len(head) < _CHUNK_MIN - 8:
            return None
        comp_len = struct.unpack_from("<I", head, 28)[0]
        if comp_len > 64:
            return None
        rec_len_bytes = self._read(pos + 9 + 32 + comp_len, 8)
        if len(rec_len_bytes) < 8:
            return None
        length = 32 + comp_len + 8 + struct.unpack("<Q", rec_len_bytes)[0]
        end = pos + 9 + length
        if end > self.size:
            return None
        try:
            records = parse_chunk(self.path, pos, self._read(pos + 9, length))
        except DataError:
            return None
        if not records:
            return None  # an empty "chunk" (zeros parse as one) is no evidence of a chunk
        self._accept_chunk(pos, end - pos, records)
        return end

    # ------------------------------------------------------------------ the walk

    def run(self) -> Layout:
        layout, path = self.layout, self.path
        pos: int | None = len(MAGIC)
        while pos is not None:
            header = self._read(pos, 9)
            if len(header) < 9:
                layout.stop_reason = "end of file" if not header else f"incomplete record header at offset {pos}"
                break
            opcode, length = header[0], struct.unpack("<Q", header[1:])[0]
            if opcode == 0 and self._zero_tail(pos):
                layout.stop_reason = f"zero-filled tail from offset {pos}"
                break
            if self.salvage and opcode not in _EXPECTED and (resume := self._chunk_by_content(pos)) is not None:
                pos = layout.valid_until = resume  # a chunk whose opcode byte is the damage
                continue
            if not _valid_opcode(opcode) or length > MAX_RECORD_BYTES:
                problem = f"invalid record opcode 0x{opcode:02x} at offset {pos}" if not _valid_opcode(opcode) \
                    else f"implausible record length {length} at offset {pos}"
                if not self.salvage:
                    raise DataError(f"{path}: {problem}")
                pos = self._salvage(pos, problem)
                continue
            end = pos + 9 + length
            if end > self.size:
                if self.salvage and (resume := self._chunk_by_content(pos)) is not None:
                    pos = layout.valid_until = resume  # a chunk whose length field is the damage
                    continue
                if self.salvage and (resume := self._find_next(pos + 1)) is not None:
                    self._damage(pos, resume - pos, f"record length {length} at offset {pos} runs past the end", False)
                    pos = resume
                    continue
                layout.stop_reason = f"incomplete record (opcode 0x{opcode:02x}) at offset {pos}"
                break
            if opcode == Opcode.DATA_END:
                layout.data_section_ended = True
                layout.valid_until = end
                layout.complete = read_footer(self.f, self.size) is not None
                layout.stop_reason = "finished" if layout.complete else "end of data section; no summary or footer"
                break
            if opcode == Opcode.FOOTER:
                layout.stop_reason = f"footer without a data end record at offset {pos}"
                break
            if opcode == Opcode.CHUNK:
                try:
                    records = parse_chunk(path, pos, self._read(pos + 9, length))
                except DataError:
                    if end == self.size or self._zero_tail(end):
                        layout.stop_reason = f"torn last chunk at offset {pos}"
                        break
                    if not self.salvage:
                        raise
                    pos = self._salvage(pos, "chunk fails its CRC or does not decode", end, counted=True)
                    continue
                self._accept_chunk(pos, end - pos, records)
            elif opcode in _PARSERS:
                try:
                    record = self._parse(opcode, self._read(pos + 9, length))
                    if isinstance(record, Message) and record.channel_id not in layout.channels:
                        raise ValueError(f"message on unknown channel {record.channel_id}")
                except Exception as exc:  # noqa: BLE001
                    problem = f"corrupt record (opcode 0x{opcode:02x}) at offset {pos}: {exc}"
                    if not self.salvage:
                        raise DataError(f"{path}: {problem}") from None
                    pos = self._salvage(pos, problem, end)
                    continue
                if isinstance(record, Metadata):
                    layout.metadata.append(record)
                elif isinstance(record, Attachment):
                    layout.attachments.append(record)
                elif isinstance(record, MessageIndex):
                    self._on_index(record)
                elif isinstance(record, Message):
                    self._add([record])
                    layout.loose.append(LooseRef(pos, end - pos, record.log_time, record.channel_id))
                else:
                    self._add([record])
            pos = layout.valid_until = end
        layout.valid_until = max(layout.valid_until, len(MAGIC))
        return layout


def scan(path: Path, f: IO[bytes], size: int, salvage: bool = False) -> Layout:
    """Walk the data section (see module docstring)."""
    return _Scanner(path, f, size, salvage).run()

