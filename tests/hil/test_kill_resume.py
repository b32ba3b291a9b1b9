"""kill -9 in the middle of a run, then `nbs-edge run --resume`: no recorded view is lost and training
continues from the checkpoint step."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from nbs_edge.config import config_to_toml
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config


def recorded_view_names(path: Path) -> list[str]:
    with SessionReader(path) as r:
        return [m["name"] for _, m in r.json_messages(VIEWS_TOPIC)]


def test_kill9_then_resume(tmp_path):
    cfg = tiny_config(train={"steps": 240, "checkpoint_every": 20},
                      supervisor={"select_every": 60, "views_to_add": 3})
    cfg_file = tmp_path / "cfg.toml"
    cfg_file.write_text(config_to_toml(cfg))
    out = tmp_path / "session"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "nbs_edge", "run", "--config", str(cfg_file), "--out", str(out),
                             "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:  # kill once a selected view has been added and training went on
            state = json.loads((out / "state.json").read_text()) if (out / "state.json").exists() else {}
            if len(state.get("view_steps", [])) >= 1 and state.get("step", 0) > state["view_steps"][0]:
                break
            assert proc.poll() is None, "run ended before it could be killed"
            time.sleep(0.2)
        else:
            raise AssertionError("run never reached its first selected view")
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_state = json.loads((out / "state.json").read_text())
    before = recorded_view_names(out / "session.mcap")  # a truncated file: read as far as it goes
    assert len(before) >= cfg.supervisor.initial_views + 1

    res = subprocess.run([sys.executable, "-m", "nbs_edge", "run", "--resume", str(out), "--quiet"],
                         capture_output=True, text=True, env=env, timeout=400)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == cfg.train.steps
    with SessionReader(out / "session.resume-1.mcap") as r:
        events = [m for _, m in r.json_messages("/events")]
        after = [m["name"] for _, m in r.json_messages(VIEWS_TOPIC)]
    resumed = next(e for e in events if e["kind"] == "resumed")
    assert resumed["data"]["step"] >= killed_state["step"] - cfg.train.checkpoint_every  # from the checkpoint
    assert resumed["data"]["step"] > 0
    final_views = metrics["views"]
    assert set(before) <= set(json.loads((out / "state.json").read_text())["views"])  # nothing recorded was lost
    assert final_views == len(set(before) | set(after))
