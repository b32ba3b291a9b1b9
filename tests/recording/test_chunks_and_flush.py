"""The file on disk: zstd chunks within the size bound, flushed at least every flush interval."""

from __future__ import annotations

import shutil
import time

import numpy as np
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from nbs_edge.config import RecordingConfig
from nbs_edge.hal.readings import Provenance, RgbdFrame
from nbs_edge.recording import SessionReader, SessionWriter
from tests.recording.session_builder import build_session


def _chunks(path) -> list[Chunk]:
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_chunks_are_zstd_and_within_the_bound(tmp_path):
    cfg = RecordingConfig(chunk_size_bytes=16 * 1024)
    s = build_session(tmp_path / "s.mcap", n_views=30, cfg=cfg)
    chunks = _chunks(s.path)
    assert len(chunks) > 5
    assert all(c.compression == "zstd" for c in chunks)
    assert max(c.uncompressed_size for c in chunks) <= cfg.chunk_size_bytes
    assert sum(len([r for r in breakup_chunk(c) if isinstance(r, Message)]) for c in chunks) == \
        SessionReader(s.path).message_count


def test_default_bound_is_one_mebibyte(tmp_path):
    rng = np.random.default_rng(0)
    from nbs_edge.geometry import PinholeCamera

    cam = PinholeCamera(320, 240, 300.0, 300.0, 160.0, 120.0)
    with SessionWriter(tmp_path / "big.mcap") as w:
        for i in range(12):  # ~0.4 MB of incompressible PNG + depth per frame
            color = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
            depth = (rng.integers(0, 4000, (240, 320)) / 1000).astype(np.float32)
            w.write_rgbd(RgbdFrame(color, depth, cam, Provenance("camera0", i, 1000 + i)))
    chunks = _chunks(tmp_path / "big.mcap")
    assert len(chunks) >= 4
    assert max(c.uncompressed_size for c in chunks) <= 1 << 20


def test_a_message_larger_than_the_bound_gets_its_own_chunk(tmp_path):
    cfg = RecordingConfig(chunk_size_bytes=8 * 1024)
    big = np.random.default_rng(1).normal(size=(60, 80)).astype(np.float32)  # 19 KB
    with SessionWriter(tmp_path / "o.mcap", cfg) as w:
        w.write_json("/events", {"kind": "before"}, 1)
        w.write_image("/camera/camera0/aligned_depth", big, 2)
        w.write_json("/events", {"kind": "after"}, 3)
    per_chunk = [[r for r in breakup_chunk(c) if isinstance(r, Message)] for c in _chunks(tmp_path / "o.mcap")]
    assert [[m.log_time - w.clock_offset_ns for m in msgs] for msgs in per_chunk] == [[1], [2], [3]]
    with SessionReader(tmp_path / "o.mcap") as r:
        (_, back), = r.images("/camera/camera0/aligned_depth")
    assert np.array_equal(back, big)


def test_idle_writer_flushes_within_the_interval(tmp_path):
    cfg = RecordingConfig(flush_interval_s=0.2)
    w = SessionWriter(tmp_path / "idle.mcap", cfg)
    try:
        w.write_json("/events", {"kind": "only"}, 1)
        time.sleep(0.5)  # no more writes: the background flusher must write the chunk
        shutil.copy(tmp_path / "idle.mcap", tmp_path / "snap.mcap")
    finally:
        w.close()
    with SessionReader(tmp_path / "snap.mcap") as snap:
        assert not snap.complete and snap.recovered == 1


def test_a_crash_loses_at_most_the_last_flush_interval(tmp_path):
    interval = 0.2
    w = SessionWriter(tmp_path / "live.mcap", RecordingConfig(flush_interval_s=interval))
    written: list[float] = []
    try:
        t_end = time.monotonic() + 1.2
        i = 0
        while time.monotonic() < t_end:
            w.write_json("/metrics", {"step": i}, 1000 + i, "nbs.Metrics")
            written.append(time.monotonic())
            i += 1
            time.sleep(0.01)
        shutil.copy(tmp_path / "live.mcap", tmp_path / "crash.mcap")  # what a power cut would leave
        t_snap = time.monotonic()
        flushes = w.flushes
    finally:
        w.close()
    with SessionReader(tmp_path / "crash.mcap") as snap:
        assert not snap.complete
        steps = [obj["step"] for _, obj in snap.json_messages("/metrics")]
    assert steps == list(range(len(steps)))  # a prefix, nothing reordered
    must_have = sum(1 for t in written if t < t_snap - interval - 0.15)  # slack for a loaded CPU
    assert len(steps) >= must_have > 0
    assert 4 <= flushes <= 12  # about one flush per interval, not one per message


def test_a_full_disk_at_a_flush_is_a_storage_full_error_naming_the_recording(tmp_path, monkeypatch):
    import errno

    import pytest

    from nbs_edge.errors import StorageFullError
    from nbs_edge.recording import writer as writer_module

    path = tmp_path / "s.mcap"
    w = SessionWriter(path)
    w.write_json("/events", {"kind": "before"}, 1)
    w.flush()
    size_before = path.stat().st_size

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer_module.os, "fsync", full)
    w.write_json("/events", {"kind": "during"}, 2)
    with pytest.raises(StorageFullError, match="disk full: flushing the session recording") as info:
        w.flush()
    assert info.value.path == str(path) and info.value.free_bytes is not None and info.value.needed_bytes > 0
    assert isinstance(info.value.__cause__, OSError) and info.value.__cause__.errno == errno.ENOSPC
    monkeypatch.undo()
    w.close()
    assert path.stat().st_size >= size_before  # what was flushed before the failure is still there
    assert [m["kind"] for _, m in SessionReader(path).json_messages("/events")][0] == "before"


def test_an_unrelated_os_error_at_a_flush_stays_what_it_was(tmp_path, monkeypatch):
    import errno

    import pytest

    from nbs_edge.errors import StorageFullError
    from nbs_edge.recording import writer as writer_module

    w = SessionWriter(tmp_path / "s.mcap")
    w.write_json("/events", {"kind": "x"}, 1)

    def broken(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(writer_module.os, "fsync", broken)
    with pytest.raises(OSError) as info:
        w.flush()
    assert not isinstance(info.value, StorageFullError) and info.value.errno == errno.EIO
    monkeypatch.undo()
    w.close()
