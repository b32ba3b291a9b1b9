"""Rewrite a truncated or unfinished session MCAP into a finished, indexed one."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from nbs_edge.config import RecordingConfig
from nbs_edge.errors import DataError
from nbs_edge.recording.reader import SessionReader
from nbs_edge.recording.writer import PROFILE


@dataclass(frozen=True)
class RecoverStats:
    messages: int  # messages written to the output
    channels: int
    schemas: int
    was_complete: bool  # the input was already a finished file
    lost_bytes: int  # input bytes after the last complete chunk
    stop_reason: str
    corrupt_chunks: int  # chunks skipped (only with skip_corrupt)


def recover(in_path: str | Path, out_path: str | Path, cfg: RecordingConfig | None = None,
            skip_corrupt: bool = False) -> RecoverStats:
    """Copy every readable message of ``in_path`` (same channels, times, sequences, bytes) to ``out_path``.

    The output is written to a temporary name and renamed when finished, so it is never half-written.
    """
    in_path, out_path = Path(in_path), Path(out_path)
    if in_path.resolve() == out_path.resolve():
        raise DataError(f"{out_path}: recover needs an output different from the input")
    if out_path.is_dir():
        raise DataError(f"{out_path}: is a folder; give the file to write, e.g. {out_path / in_path.name}")
    if not out_path.parent.is_dir():
        raise DataError(f"{out_path}: folder {out_path.parent} does not exist")
    cfg = cfg or RecordingConfig()
    tmp = out_path.with_name(out_path.name + ".part")
    with SessionReader(in_path, skip_corrupt=skip_corrupt) as reader, open(tmp, "wb") as f:
        layout = reader.layout
        writer = Writer(f, chunk_size=cfg.chunk_size_bytes, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="nbs-edge recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in layout.schemas.items()}
        channel_ids = {}
        for ch in layout.channels.values():
            channel_ids[ch.topic, ch.schema_id] = writer.register_channel(ch.topic, ch.message_encoding,
                                                                          schema_ids.get(ch.schema_id, 0),
                                                                          dict(ch.metadata))
        by_topic = {ch.topic: (ch.topic, ch.schema_id) for ch in layout.channels.values()}
        count = 0
        for m in reader.messages():
            writer.add_message(channel_ids[by_topic[m.topic]], log_time=m.log_time_ns, data=m.data,
                               publish_time=m.publish_time_ns, sequence=m.sequence)
            count += 1
        for name, data in reader.metadata().items():
            writer.add_metadata(name, data)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
        stats = RecoverStats(count, len(channel_ids), len(schema_ids), reader.complete, reader.lost_bytes,
                             reader.stop_reason, len(layout.corrupt_chunks))
    os.replace(tmp, out_path)
    return stats
