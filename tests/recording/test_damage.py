"""A finished file with one byte flipped or 4 KiB zeroed: `info` reports the damage, `recover` keeps every
intact chunk, compared with what the ``mcap`` library still reads from the damaged bytes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from mcap.opcode import Opcode
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.config import RecordingConfig
from nbs_edge.recording import SessionReader, recover
from tests.recording.mcap_layouts import library_messages, readable_chunks, records, units, write_reference
from tests.recording.session_builder import build_session

runner = CliRunner()
CHUNKED = ["default", "no_message_index", "no_indexes", "no_summary", "uncompressed", "lz4"]


def _source(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.mcap"
    if kind == "ours":
        build_session(path, n_views=12, cfg=RecordingConfig(chunk_size_bytes=12 * 1024))
    else:
        write_reference(path, kind)
    return path


def _damages(data: bytes) -> list[tuple[str, int, int, bytes]]:
    """(name, offset, length, replacement) of each damage tried on ``data``."""
    chunks = [(s, e) for op, s, e in records(data) if op == Opcode.CHUNK]
    indexes = [(s, e) for op, s, e in records(data) if op == Opcode.MESSAGE_INDEX]
    out = []

    def flip(name: str, at: int) -> None:
        out.append((name, at, 1, bytes([data[at] ^ 0x5A])))

    for k in sorted({1, len(chunks) // 2, len(chunks) - 2}):
        s, e = chunks[k]
        flip(f"chunk{k}-opcode", s)
        flip(f"chunk{k}-length-low", s + 1)
        flip(f"chunk{k}-length-high", s + 6)
        flip(f"chunk{k}-crc", s + 9 + 24)
        flip(f"chunk{k}-data", (s + e) // 2)
    if indexes:
        s, e = indexes[len(indexes) // 2]
        flip("message-index", s + 12)
    for frac in (0.25, 0.5, 0.75):
        flip(f"byte-at-{frac}", int(len(data) * frac))
    flip("summary", len(data) - 100)
    for frac in (0.3, 0.5, 0.7):
        at = int(len(data) * frac)
        out.append((f"zero-4k-at-{frac}", at, 4096, bytes(4096)))
    s, _ = chunks[len(chunks) // 3]
    out.append(("zero-4k-from-a-chunk-start", s, 4096, bytes(4096)))
    return out


def _key(m) -> tuple:
    return (m.topic, m.file_log_time_ns, m.file_publish_time_ns, m.sequence, m.data)  # as stored


@pytest.mark.parametrize("kind", ["ours", *CHUNKED])
def test_recover_keeps_every_chunk_the_library_still_reads(tmp_path, kind):
    src = _source(tmp_path, kind)
    data = src.read_bytes()
    pristine = library_messages(src)
    pristine_units = units(data)
    total = sum(pristine.values())
    for name, at, n, repl in _damages(data):
        bad = tmp_path / "bad.mcap"
        damaged = data[:at] + repl + data[at + n:]
        bad.write_bytes(damaged)
        out = tmp_path / "fixed.mcap"
        stats = recover(bad, out)
        got = library_messages(out)
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([src.name, "bad.mcap", "fixed.mcap"])
        assert not got - pristine, name  # nothing invented: every message byte-identical to one of the original
        intact = Counter(k for s, e, msgs in pristine_units if e <= at or s >= at + n for k in msgs)
        assert not intact - got, f"{name}: {sum((intact - got).values())} messages of untouched chunks lost"
        assert not readable_chunks(damaged, pristine_units) - got, f"{name}: a chunk the library reads was lost"
        assert stats.messages == sum(got.values())
        if stats.lost_messages is not None:
            assert stats.messages + stats.lost_messages == total, name  # the loss is counted exactly
        with SessionReader(bad, skip_corrupt=True) as r:
            assert Counter(_key(m) for m in r.messages()) == got, name
        res = runner.invoke(app, ["record", "info", str(bad)], env={"COLUMNS": "200"})
        assert res.exit_code == 0, f"{name}: {res.output}"
        if sum(got.values()) < total:
            assert "CORRUPT" in res.output or "TRUNCATED" in res.output, name
            assert "status: complete" not in res.output, name
        out.unlink()


def test_the_issue_case_one_flipped_byte_in_a_finished_session(tmp_path):
    """One byte flipped mid-chunk of our own finished session: info says CORRUPT with the messages lost,
    recover writes every other message (it used to write none)."""
    src = _source(tmp_path, "ours")
    data = bytearray(src.read_bytes())
    chunks = [(s, e) for op, s, e in records(bytes(data)) if op == Opcode.CHUNK]
    s, e = chunks[len(chunks) // 2]
    data[(s + e) // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    total = sum(library_messages(src).values())
    in_chunk = sum(len(msgs) for start, _, msgs in units(src.read_bytes()) if start == s)
    res = runner.invoke(app, ["record", "info", str(bad)], env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "status: CORRUPT" in res.output, res.output
    assert f"{in_chunk} messages lost, {total - in_chunk} readable" in res.output and f"offset {s}" in res.output
    for flag in ([], ["--skip-corrupt"]):
        res = runner.invoke(app, ["record", "recover", str(bad), str(tmp_path / "fixed.mcap"), *flag])
        assert res.exit_code == 0, res.output
        assert f"wrote {total - in_chunk} messages" in res.output and f"{in_chunk} messages lost" in res.output
        assert sum(library_messages(tmp_path / "fixed.mcap").values()) == total - in_chunk
    res = runner.invoke(app, ["record", "recover", str(bad), str(tmp_path / "strict.mcap"), "--fail-on-corrupt"])
    assert res.exit_code == 2 and f"corrupt chunk at offset {s}" in res.output
    assert not (tmp_path / "strict.mcap").exists() and not (tmp_path / "strict.mcap.part").exists()


@pytest.mark.parametrize("kind", ["unchunked", "unchunked_no_summary"])
def test_unchunked_damage_loses_only_the_damaged_messages(tmp_path, kind):
    """Loose messages carry no CRC: a flip inside one is not detectable, but no untouched message is lost."""
    src = _source(tmp_path, kind)
    data = src.read_bytes()
    pristine_units = units(data)
    for frac, n in [(0.25, 1), (0.5, 1), (0.75, 1), (0.4, 4096), (0.6, 300)]:
        at = int(len(data) * frac)
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(data[:at] + bytes(b ^ 0x5A for b in data[at:at + n]) + data[at + n:])
        stats = recover(bad, tmp_path / "fixed.mcap")
        got = library_messages(tmp_path / "fixed.mcap")
        intact = Counter(k for s, e, msgs in pristine_units if e <= at or s >= at + n for k in msgs)
        assert not intact - got and stats.messages <= 240, (frac, n)


def test_summary_only_truncation_reports_zero_messages_lost(tmp_path):
    """Cut after the data section: every message is intact; the report says 0 messages lost, not bytes."""
    src = _source(tmp_path, "ours")
    data = src.read_bytes()
    data_end = next(s for op, s, _ in records(data) if op == Opcode.DATA_END)
    total = sum(library_messages(src).values())
    for cut in (data_end + 13, len(data) - 8, len(data) - 30):
        path = tmp_path / "cut.mcap"
        path.write_bytes(data[:cut])
        res = runner.invoke(app, ["record", "info", str(path)], env={"COLUMNS": "200"})
        assert res.exit_code == 0 and "TRUNCATED" in res.output, res.output
        assert f"recovered all {total} messages" in res.output and "0 messages lost" in res.output
        assert "bytes" not in res.output.split("status:")[1].split("\n")[0]
        res = runner.invoke(app, ["record", "recover", str(path), str(tmp_path / "fixed.mcap")])
        assert res.exit_code == 0 and f"wrote {total} messages" in res.output and "missing" not in res.output


def test_random_damage_never_escapes_as_a_raw_exception(tmp_path):
    """Salvage reading and recover of randomly damaged files: a result or a DataError, never anything else,
    and never a message that was not in the original."""
    import numpy as np

    from nbs_edge.errors import DataError

    src = _source(tmp_path, "ours")
    data = src.read_bytes()
    pristine = library_messages(src)
    rng = np.random.default_rng(7)
    for i in range(40):
        at = int(rng.integers(8, len(data) - 1))
        n = int(rng.integers(1, 6000))
        junk = rng.integers(0, 256, n, dtype=np.uint8).tobytes() if i % 2 else bytes(n)
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(data[:at] + junk + data[at + n:] if i % 3 else data[:at] + junk)
        try:
            recover(bad, tmp_path / "fixed.mcap")
        except DataError:
            continue
        assert not library_messages(tmp_path / "fixed.mcap") - pristine, (at, n)
