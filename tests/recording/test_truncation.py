"""Truncated, zero-filled, torn and garbled files: recovered to the last complete chunk, or a DataError."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import breakup_chunk

from nbs_edge.config import RecordingConfig
from nbs_edge.errors import DataError
from nbs_edge.recording import SessionReader, recover
from nbs_edge.recording.layout import MAGIC
from tests.recording.session_builder import build_session


@pytest.fixture
def chunked(tmp_path):
    """A session in many small chunks, with each chunk's (offset, end, messages) from the mcap library."""
    s = build_session(tmp_path / "full.mcap", n_views=12, cfg=RecordingConfig(chunk_size_bytes=12 * 1024))
    data = s.path.read_bytes()
    reader = make_reader(io.BytesIO(data))
    chunks = []
    for ci in reader.get_summary().chunk_indexes:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[ci.chunk_start_offset + 9:])))
        msgs = [(m.channel_id, m.log_time, m.data) for m in breakup_chunk(chunk) if isinstance(m, Message)]
        chunks.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    assert len(chunks) >= 6
    return s, data, chunks


def _expected(chunks, cut):
    return [m for _, end, msgs in chunks if end <= cut for m in msgs]


def _raw(path):
    with SessionReader(path) as r:
        return sorted((m.topic, m.log_time_ns, m.data) for m in r.messages())


def test_cut_at_many_offsets_recovers_every_complete_chunk(chunked, tmp_path):
    s, data, chunks = chunked
    cuts = {12, 40}
    for start, end, _ in chunks:
        cuts |= {start, start + 10, (start + end) // 2, end - 1, end, end + 5}
    cuts.add(len(data) - 30)  # inside the summary section: all chunks complete
    for cut in sorted(c for c in cuts if c < len(data)):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        with SessionReader(path) as r:
            want = _expected(chunks, cut)
            assert not r.complete, cut
            assert r.recovered == len(want), cut
            assert r.lost_bytes == cut - r.layout.valid_until
            got = sorted((m.file_log_time_ns, m.data) for m in r.messages())
            assert r.clock_offset_ns > 0 or not want, cut  # the clock record comes before every chunk
        assert got == sorted((t, d) for _, t, d in want), cut


def test_recover_writes_a_file_the_indexed_reader_opens(chunked, tmp_path):
    s, data, chunks = chunked
    cut = (chunks[3][0] + chunks[3][1]) // 2  # inside chunk 3
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    stats = recover(tmp_path / "cut.mcap", tmp_path / "fixed.mcap")
    want = _expected(chunks, cut)
    assert stats.messages == len(want) and not stats.was_complete and stats.lost_bytes > 0
    with open(tmp_path / "fixed.mcap", "rb") as f:
        lib = make_reader(f)
        summary = lib.get_summary()
        assert summary is not None and summary.statistics.message_count == len(want)
        assert sum(1 for _ in lib.iter_messages()) == len(want)
    with SessionReader(tmp_path / "fixed.mcap") as r:
        assert r.complete
        frames = list(r.rgbd_frames("camera0"))
    assert len(frames) >= 1
    for frame in frames:
        orig = s.frames[frame.provenance.seq]
        assert np.array_equal(frame.color, orig.color) and np.allclose(frame.T_base_camera, orig.T_base_camera, rtol=0, atol=1e-12)
    recover(tmp_path / "fixed.mcap", tmp_path / "again.mcap")  # a finished file copies unchanged
    assert _raw(tmp_path / "again.mcap") == _raw(tmp_path / "fixed.mcap")


def test_zero_filled_tail_and_torn_last_chunk_count_as_truncation(chunked, tmp_path):
    s, data, chunks = chunked
    end4 = chunks[4][1]
    (tmp_path / "zeros.mcap").write_bytes(data[:end4] + bytes(5000))
    with SessionReader(tmp_path / "zeros.mcap") as r:
        assert r.recovered == len(_expected(chunks, end4)) and "zero" in r.stop_reason
    start5, end5 = chunks[5][0], chunks[5][1]
    torn = bytearray(data[:end5])
    torn[end5 - 200:end5] = bytes(200)  # the last chunk's tail never reached the disk
    (tmp_path / "torn.mcap").write_bytes(bytes(torn))
    with SessionReader(tmp_path / "torn.mcap") as r:
        assert r.recovered == len(_expected(chunks, start5)) and "torn" in r.stop_reason


def test_garbled_middle_chunk_is_a_data_error_with_the_offset(chunked, tmp_path):
    s, data, chunks = chunked
    start2 = chunks[2][0]
    bad = bytearray(data)
    bad[start2 + 80:start2 + 120] = b"\xff" * 40
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    with SessionReader(tmp_path / "bad.mcap") as r, pytest.raises(DataError, match=f"offset {start2}"):
        list(r.messages())  # finished file: found when the chunk is read
    cut = chunks[-1][1]
    (tmp_path / "badcut.mcap").write_bytes(bytes(bad[:cut]))
    with pytest.raises(DataError, match=f"bad(cut)?.mcap: corrupt chunk at offset {start2}"):
        SessionReader(tmp_path / "badcut.mcap")  # truncated file: found by the scan
    with SessionReader(tmp_path / "badcut.mcap", skip_corrupt=True) as r:
        assert r.layout.corrupt_chunks == [start2]
        assert r.recovered == len(_expected(chunks, cut)) - len(chunks[2][2])
        frames = list(r.rgbd_frames("camera0"))  # frames cut by the lost chunk are skipped and counted
        assert 0 < len(frames) < len(s.frames) and len(frames) + r.partial_readings <= len(s.frames)
        assert all(np.array_equal(f.color, s.frames[f.provenance.seq].color) for f in frames)
    stats = recover(tmp_path / "badcut.mcap", tmp_path / "salvaged.mcap", skip_corrupt=True)
    assert stats.corrupt_chunks == 1 and SessionReader(tmp_path / "salvaged.mcap").complete


@pytest.mark.parametrize(("content", "match"), [
    (b"", "bad magic at offset 0"),
    (b"hello world, not an mcap file at all", "bad magic at offset 0"),
    (MAGIC + b"\x42" + bytes(8) + b"junk", "invalid record opcode 0x42 at offset 8"),
    (MAGIC + b"\x06" + (2**62).to_bytes(8, "little"), "implausible record length .* at offset 8"),
    (MAGIC + bytes(3) + b"\x01" * 12, "invalid record opcode 0x00 at offset 8"),
])
def test_garbage_is_a_data_error_naming_file_and_offset(tmp_path, content, match):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(content)
    with pytest.raises(DataError, match=match) as info:
        SessionReader(path)
    assert str(path) in str(info.value)


def test_random_garbage_never_escapes_as_a_raw_exception(tmp_path):
    rng = np.random.default_rng(0)
    for i in range(30):
        blob = MAGIC + rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
        path = tmp_path / f"r{i}.mcap"
        path.write_bytes(blob)
        try:
            with SessionReader(path) as r:
                list(r.messages())
        except DataError:
            pass


def test_missing_file_and_same_output_are_errors(tmp_path):
    with pytest.raises(DataError, match="not found"):
        SessionReader(tmp_path / "nope.mcap")
    s = build_session(tmp_path / "a.mcap", n_views=1)
    with pytest.raises(DataError, match="different"):
        recover(s.path, s.path)
