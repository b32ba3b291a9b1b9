"""CLI paths and files: clear rc-2 errors for folders given as files, missing folders (never created) and
non-UTF-8 configs."""

from __future__ import annotations

from typer.testing import CliRunner

from nbs_edge.cli.app import app

runner = CliRunner()


def _one_line_error(res) -> str:
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1, res.output
    return lines[0]


def test_sim_capture_out_is_a_folder(tmp_path):
    line = _one_line_error(runner.invoke(app, ["sim", "capture", "--out", str(tmp_path), "-n", "1", "-q"]))
    assert "is a folder" in line and str(tmp_path) in line


def test_sim_capture_out_in_a_missing_folder_creates_nothing(tmp_path):
    out = tmp_path / "nonexistent" / "dir" / "x.mcap"
    line = _one_line_error(runner.invoke(app, ["sim", "capture", "--out", str(out), "-n", "1", "-q"]))
    assert "does not exist" in line and str(out.parent) in line
    assert not (tmp_path / "nonexistent").exists()


def test_sim_capture_preview_in_a_missing_folder(tmp_path):
    res = runner.invoke(app, ["sim", "capture", "--out", str(tmp_path / "c.mcap"), "-n", "1", "-q",
                              "--preview", str(tmp_path / "no" / "p.png")])
    assert "--preview" in _one_line_error(res) and not (tmp_path / "c.mcap").exists()


def test_non_utf8_config_exits_2_with_one_line(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b"[camera]\nid = 'caf\xe9'\n")
    for args in (["config", "check", str(cfg)], ["config", "show", "--config", str(cfg)],
                 ["sim", "capture", "--out", str(tmp_path / "o.mcap"), "--config", str(cfg), "-q"]):
        line = _one_line_error(runner.invoke(app, args))
        assert "not UTF-8" in line and str(cfg) in line, args


def test_absurd_image_size_is_refused_before_rendering(tmp_path):
    res = runner.invoke(app, ["sim", "capture", "--out", str(tmp_path / "o.mcap"), "--size", "100000x100000", "-q"])
    assert res.exit_code == 2 and "camera.width" in res.output and "8192" in res.output
    assert not (tmp_path / "o.mcap").exists()
