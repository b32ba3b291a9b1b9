"""The CLI additions: --version, `examples DIR`, `--json` on `devices` and `record info`, `run --live`
refusing before the run starts (missing extra, port in use), and `--steps` below the selection schedule."""

from __future__ import annotations

import json
import socket
import sys
from importlib import resources

import pytest
from typer.testing import CliRunner

import nbs_edge
from nbs_edge.cli.app import app
from nbs_edge.cli.run_cmd import fit_schedule
from nbs_edge.config import load_config
from nbs_edge.recording import SessionReader
from tests.recording.session_builder import build_session

runner = CliRunner()


def test_version():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"nbs-edge {nbs_edge.__version__}"


def test_examples_copies_the_shipped_files_and_keeps_existing_ones(tmp_path):
    res = runner.invoke(app, ["examples", str(tmp_path / "ex")])
    assert res.exit_code == 0, res.output
    got = {p.relative_to(tmp_path / "ex").as_posix() for p in (tmp_path / "ex").rglob("*") if p.is_file()}
    assert {"examples/demo.toml", "examples/foxglove-layout.json", "systemd/nbs-edge.service",
            "systemd/udev/80-nbs-edge-oakd.rules"} <= got
    assert not any(name.endswith(".py") for name in got)
    shipped = resources.files("nbs_edge.examples").joinpath("demo.toml").read_bytes()
    assert (tmp_path / "ex" / "examples" / "demo.toml").read_bytes() == shipped
    (tmp_path / "ex" / "examples" / "demo.toml").write_text("# mine\n")
    res = runner.invoke(app, ["examples", str(tmp_path / "ex")])
    assert res.exit_code == 0 and "kept" in res.output
    assert (tmp_path / "ex" / "examples" / "demo.toml").read_text() == "# mine\n"
    (tmp_path / "file").write_text("x")
    res = runner.invoke(app, ["examples", str(tmp_path / "file")])
    assert res.exit_code == 2 and "not a folder" in res.output


def test_devices_json_lists_every_backend():
    from nbs_edge import registry

    res = runner.invoke(app, ["devices", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [(r["kind"], r["type"]) for r in rows] == [(b.kind, b.type) for b in registry.backends()]
    sim = next(r for r in rows if r["type"] == "sim" and r["kind"] == "camera")
    assert sim["usable"] is True and sim["real"] is False


def test_record_info_json(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=3)
    res = runner.invoke(app, ["record", "info", str(s.path), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    with SessionReader(s.path) as r:
        assert info["messages"] == r.message_count and info["complete"] is True
        assert {t["topic"]: t["messages"] for t in info["topics"]} == {t.topic: t.count for t in r.topic_info()}
        assert (info["start_ns"], info["end_ns"]) == r.time_span_ns
    assert info["start_utc"].startswith("20") and info["status"][0].startswith("status: complete")


def _no_session_written(tmp_path) -> bool:
    return not (tmp_path / "run").exists()


def test_run_live_without_the_extra_names_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    res = runner.invoke(app, ["run", "--mock", "--live", "--out", str(tmp_path / "run"), "--quiet"])
    assert res.exit_code == 2
    assert "pip install 'nbs-edge[live]'" in res.output
    assert _no_session_written(tmp_path)


@pytest.mark.parametrize("which", ["--live-port", "--viewer-port"])
def test_run_live_on_a_port_in_use_fails_before_the_run(tmp_path, which):
    pytest.importorskip("foxglove")
    pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        other = "--viewer-port" if which == "--live-port" else "--live-port"
        res = runner.invoke(app, ["run", "--mock", "--live", which, str(port), other, "0", "--out",
                                  str(tmp_path / "run"), "--quiet"])
    assert res.exit_code == 2, res.output
    assert f"127.0.0.1:{port}" in res.output and "cannot listen" in res.output
    assert _no_session_written(tmp_path)


def test_steps_below_the_selection_schedule_scale_it():
    cfg = load_config(None, {"train": {"steps": 300}, "supervisor": {"select_every": 250, "views_to_add": 4}})
    warning = fit_schedule(cfg)
    assert warning and "select_every scaled to 60" in warning
    assert cfg.supervisor.select_every == 60  # 4 selections at 60..240, all before step 300
    assert fit_schedule(cfg) is None  # it fits now
    ok = load_config(None, {"train": {"steps": 1500}, "supervisor": {"select_every": 250, "views_to_add": 4}})
    assert fit_schedule(ok) is None and ok.supervisor.select_every == 250
