"""`nbs-edge run` and its session folders: finished state, resume of a finished or a non-session
folder, one folder per start under --runs-dir (the newest resumed while unfinished), backend
option typos at `config check`, and a Kortex twin port that is already taken."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.cli.run_cmd import session_folder
from nbs_edge.config import config_to_toml, parse_config
from nbs_edge.errors import ConfigError
from tests.hil.conftest import tiny_config

runner = CliRunner()


def _config_file(tmp_path: Path, **sections) -> Path:
    path = tmp_path / "cfg.toml"
    path.write_text(config_to_toml(tiny_config(train={"steps": 40}, supervisor={"views_to_add": 1, "select_every": 20},
                                               **sections)))
    return path


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("finished")
    res = runner.invoke(app, ["run", "--config", str(_config_file(tmp)), "--out", str(tmp / "s"), "--quiet"])
    return tmp / "s", res


def test_a_completed_run_is_marked_finished(finished):
    out, res = finished
    assert res.exit_code == 0, res.output
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] is True and state["step"] == 40


def test_resume_of_a_finished_session_says_so_and_trains_nothing(finished):
    out, _ = finished
    before = (out / "checkpoints" / "last.pt").stat().st_mtime_ns
    res = runner.invoke(app, ["run", "--resume", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "finished" in res.output and "nothing to resume" in res.output
    assert (out / "checkpoints" / "last.pt").stat().st_mtime_ns == before
    assert not (out / "session.resume-1.mcap").exists()


def test_resume_of_a_folder_that_is_not_a_session_exits_2(tmp_path):
    (tmp_path / "junk").mkdir()
    for folder in (tmp_path / "junk", tmp_path / "absent"):
        res = runner.invoke(app, ["run", "--resume", str(folder)])
        assert res.exit_code == 2
        assert str(folder) in res.output and ("not a session folder" in res.output or "no such" in res.output)


def test_runs_dir_makes_a_folder_per_start_and_resumes_the_newest_unfinished(tmp_path):
    cfg = tiny_config()
    runs = tmp_path / "runs"
    first, resume = session_folder(None, runs, cfg)
    assert not resume and first.parent == runs
    first.mkdir(parents=True)
    (first / "state.json").write_text(json.dumps({"step": 10, "views": [], "finished": False}))
    again, resume = session_folder(None, runs, cfg)
    assert again == first and resume  # a restart after a crash continues the same session
    (first / "state.json").write_text(json.dumps({"step": 40, "views": [], "finished": True}))
    nxt, resume = session_folder(None, runs, cfg)
    assert nxt != first and nxt.parent == runs and not resume  # a finished one is never reopened
    assert session_folder(tmp_path / "exact", None, cfg) == (tmp_path / "exact", False)


def test_an_option_typo_fails_config_check_with_path_and_suggestion(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[camera.options]\nfsp = 30\n\n[arm]\ntype = "kortex_twin"\n[arm.options]\ntwin_prot = 1\n')
    res = runner.invoke(app, ["config", "check", str(bad)])
    assert res.exit_code == 2
    assert "camera.options.fsp: unknown key; did you mean 'camera.fps'?" in res.output
    assert "arm.options.twin_prot: unknown key; did you mean 'twin_port'?" in res.output


def test_sim_priors_on_a_real_camera_are_a_config_error():
    with pytest.raises(ConfigError, match="priors.mono_depth.type: 'sim' needs a twin camera"):
        parse_config({"camera": {"type": "oakd"}, "priors": {"mono_depth": {"type": "sim"}}})
    parse_config({"camera": {"type": "oakd"}})  # 'auto' (the default) is fine: fallback on a real rig


def test_a_kortex_twin_port_in_use_fails_before_anything_moves(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cfg = _config_file(tmp_path, arm={"type": "kortex_twin", "options": {"twin_port": port}})
        res = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(tmp_path / "s"), "--quiet"])
    assert res.exit_code == 1
    assert f"cannot listen on 127.0.0.1:{port}" in res.output and "twin_port" in res.output
    assert not (tmp_path / "s" / "state.json").exists()  # nothing captured, nothing trained


def test_a_config_error_found_only_at_run_time_exits_2(tmp_path, monkeypatch):
    """Kortex credentials are read when the arm connects: missing, that is still a config error (no restart loop)."""
    monkeypatch.delenv("NBS_KORTEX_USERNAME", raising=False)
    monkeypatch.delenv("NBS_KORTEX_PASSWORD", raising=False)
    cfg = _config_file(tmp_path, arm={"type": "kortex", "port": 1})
    res = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(tmp_path / "s"), "--quiet"])
    assert res.exit_code == 2
    assert "credentials missing" in res.output and "NBS_KORTEX_PASSWORD" in res.output
