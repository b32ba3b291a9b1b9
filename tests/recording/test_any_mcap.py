"""`info`, the reader and `recover` on every layout of the reference ``mcap`` writer: unchunked, without
message indexes, without a summary section (valid, not truncated), ... compared with the ``mcap`` library."""

from __future__ import annotations

from collections import Counter

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.recording import SessionReader, recover
from tests.recording.mcap_layouts import LAYOUTS, library_messages, write_reference

runner = CliRunner()


def _ours(path) -> Counter:
    with SessionReader(path) as r:
        return Counter((m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in r.messages())


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_reader_reads_every_message_of_each_layout(tmp_path, layout):
    path = tmp_path / f"{layout}.mcap"
    write_reference(path, layout)
    want = library_messages(path)
    assert sum(want.values()) == 240
    with SessionReader(path) as r:
        assert r.complete, r.stop_reason
        assert not r.layout.tail_lost and r.lost_bytes == 0
        assert r.message_count == 240 and r.count("/raw") == 80
        assert r.verify() == []
        assert r.metadata() == {"run": {"operator": "test", "i": "120"}}
        times = [m.log_time_ns for m in r.messages()]
    assert times == sorted(times)
    assert _ours(path) == want


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_info_says_complete_for_each_layout(tmp_path, layout):
    path = tmp_path / f"{layout}.mcap"
    write_reference(path, layout)
    res = runner.invoke(app, ["record", "info", str(path)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "status: complete" in res.output and "TRUNCATED" not in res.output and "messages: 240" in res.output


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_recover_of_a_valid_file_keeps_every_message(tmp_path, layout):
    path, out = tmp_path / f"{layout}.mcap", tmp_path / "out.mcap"
    write_reference(path, layout)
    stats = recover(path, out)
    assert stats.was_complete and stats.messages == 240 and stats.corrupt_chunks == 0 and not stats.tail_lost
    assert library_messages(out) == library_messages(path)
    with open(out, "rb") as f:
        lib = make_reader(f)
        summary = lib.get_summary()
        assert summary.statistics.message_count == 240
        assert [(a.name, a.data) for a in lib.iter_attachments()] == [("calib.json", b'{"fx": 1}')]
        assert {ch.topic: dict(ch.metadata) for ch in summary.channels.values()}["/raw"] == {"note": "schemaless"}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, "out.mcap"])


@pytest.mark.parametrize("layout", ["default", "unchunked", "no_summary", "unchunked_no_summary"])
def test_truncating_a_reference_file_keeps_what_precedes_the_cut(tmp_path, layout):
    """Cut inside the data section: what the cut left complete is read; the summary's loss costs nothing."""
    path = tmp_path / "full.mcap"
    write_reference(path, layout)
    data = path.read_bytes()
    full = library_messages(path)
    for frac in (0.3, 0.6):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        with SessionReader(cut) as r:
            assert not r.complete and r.layout.tail_lost
            got = Counter((m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in r.messages())
        assert 0 < sum(got.values()) < 240 and not got - full  # a subset, byte-identical
