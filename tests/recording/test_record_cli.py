"""`nbs-edge record info|recover` through the root typer app."""

from __future__ import annotations

from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.config import RecordingConfig
from nbs_edge.recording import SessionReader
from tests.recording.session_builder import build_session

runner = CliRunner()


def test_info_lists_topics_counts_span_and_schemas(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=4)
    res = runner.invoke(app, ["record", "info", str(s.path)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    lines = {line.split("│")[1].strip(): line for line in res.output.splitlines() if line.count("│") >= 4}
    assert set(lines) >= {"/camera/camera0/color", "/camera/camera0/depth", "/tf", "/arm/arm0/joint_states",
                          "/events", "/tactile/tactile0/image"}
    assert lines["/camera/camera0/color"].split("│")[4].strip() == "4"
    assert lines["/tf"].split("│")[4].strip() == "4"  # base -> arm0/tcp of each arm state
    assert lines["/camera/camera0/pose"].split("│")[4].strip() == "4"
    assert "foxglove.CompressedImage" in lines["/camera/camera0/color"]
    assert "status: complete" in res.output and "0.300 s" in res.output
    assert "nbs.Event (jsonschema)" in res.output
    assert "metadata: clock (2 keys)" in res.output  # only the writer's clock record


def test_info_reports_truncation_and_recover_fixes_it(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=10, cfg=RecordingConfig(chunk_size_bytes=16 * 1024))
    data = s.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    # count as the CLI reads: skipping corrupt regions (its scan may find intact records after the torn
    # chunk, depending on where the cut falls in the compressed bytes, which the wall-clock log times vary)
    with SessionReader(cut, skip_corrupt=True) as r:
        r.verify()
        recovered = r.recovered
    res = runner.invoke(app, ["record", "info", str(cut)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "TRUNCATED" in res.output and f"recovered {recovered} messages" in res.output
    out = tmp_path / "fixed.mcap"
    res = runner.invoke(app, ["record", "recover", str(cut), str(out)])
    assert res.exit_code == 0, res.output
    assert f"wrote {recovered} messages" in res.output
    res = runner.invoke(app, ["record", "info", str(out)], env={"COLUMNS": "200"})
    assert "status: complete" in res.output and f"messages: {recovered}" in res.output


def test_garbage_exits_2_with_the_reason(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"definitely not mcap")
    res = runner.invoke(app, ["record", "info", str(bad)])
    assert res.exit_code == 2 and "bad magic at offset 0" in res.output
    res = runner.invoke(app, ["record", "recover", str(bad), str(tmp_path / "o.mcap")])
    assert res.exit_code == 2 and "bad magic" in res.output
    assert not (tmp_path / "o.mcap").exists()


def test_recover_into_a_folder_or_a_missing_folder_is_a_clear_error(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=2)
    out_dir = tmp_path / "existing"
    out_dir.mkdir()
    res = runner.invoke(app, ["record", "recover", str(s.path), str(out_dir)])
    assert res.exit_code == 2 and "is a folder" in res.output and "Traceback" not in res.output
    assert list(out_dir.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["existing", "s.mcap"]
    res = runner.invoke(app, ["record", "recover", str(s.path), str(tmp_path / "no" / "o.mcap")])
    assert res.exit_code == 2 and "does not exist" in res.output and not (tmp_path / "no").exists()
