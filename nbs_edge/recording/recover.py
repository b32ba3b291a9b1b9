"""Rewrite a truncated, unfinished or damaged MCAP into a finished, indexed one (every intact message kept)."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from nbs_edge.config import RecordingConfig
from nbs_edge.errors import DataError
from nbs_edge.recording.reader import SessionReader
from nbs_edge.recording.writer import PROFILE
from nbs_edge.storage import fsync_dir


@dataclass(frozen=True)
class RecoverStats:
    messages: int  # messages written to the output
    channels: int
    schemas: int
    was_complete: bool  # the input was already a finished file
    lost_bytes: int  # input bytes after the last readable record (0 for a finished file)
    stop_reason: str
    corrupt_chunks: int  # damaged regions skipped (a corrupt chunk each, usually)
    lost_messages: int | None = 0  # messages known lost to the damage; None: some of it cannot be counted
    tail_lost: bool = False  # the input stopped before the end of its data section (messages after it missing)


def recover(in_path: str | Path, out_path: str | Path, cfg: RecordingConfig | None = None,
            skip_corrupt: bool = True) -> RecoverStats:
    """Copy every readable message of ``in_path`` (same channels, times, sequences, bytes) to ``out_path``.

    Corrupt chunks are skipped (``skip_corrupt=False``: a DataError instead) and every intact one kept;
    metadata and attachments are copied. The output is written to ``<out>.part``, fsynced and renamed
    when finished, so it is never half-written, and the ``.part`` file is removed on any failure.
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
    try:
        with SessionReader(in_path, skip_corrupt=skip_corrupt) as reader:
            stats = _copy(reader, tmp, cfg)
        os.replace(tmp, out_path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(out_path.parent)
    return stats


def _copy(reader: SessionReader, tmp: Path, cfg: RecordingConfig) -> RecoverStats:
    layout = reader.layout
    with open(tmp, "wb") as f:
        writer = Writer(f, chunk_size=cfg.chunk_size_bytes, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="nbs-edge recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in layout.schemas.items()}
        channel_ids = {cid: writer.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                    dict(ch.metadata))
                       for cid, ch in layout.channels.items()}
        count = 0
        for m in reader.messages():
            writer.add_message(channel_ids[m.channel_id], log_time=m.file_log_time_ns, data=m.data,
                               publish_time=m.file_publish_time_ns, sequence=m.sequence)
            count += 1
        for meta in layout.metadata:
            writer.add_metadata(meta.name, dict(meta.metadata))
        for a in layout.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    if layout.complete and not layout.damage and count != layout.message_count:
        raise DataError(f"{reader.path}: read {count} messages of a finished file that holds {layout.message_count}")
    return RecoverStats(count, len(channel_ids), len(schema_ids), reader.complete, reader.lost_bytes,
                        reader.stop_reason, len(layout.damage), layout.lost_messages, layout.tail_lost)
