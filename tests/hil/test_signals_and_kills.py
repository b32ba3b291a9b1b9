"""Signals and kills as an operator or systemd delivers them, against a real `nbs-edge run` process:
two signals in a row, a third that forces the exit, and kill -9 during the initial views."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nbs_edge.config import config_to_toml
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def start(tmp_path: Path, **sections) -> tuple[subprocess.Popen, Path]:
    cfg_file = tmp_path / "cfg.toml"
    cfg_file.write_text(config_to_toml(tiny_config(**sections)))
    out = tmp_path / "session"
    proc = subprocess.Popen([sys.executable, "-m", "nbs_edge", "run", "--config", str(cfg_file), "--out", str(out),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    return proc, out


def wait_for_state(proc: subprocess.Popen, out: Path, ok, timeout: float = 240.0) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            state = json.loads((out / "state.json").read_text())
        except (OSError, ValueError):
            state = {}
        if state and ok(state):
            return state
        assert proc.poll() is None, "the run ended early: " + proc.communicate()[1][-2000:]
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the run never reached the awaited state")


def training(state: dict) -> bool:
    return state.get("phase") == "training" and state.get("step", 0) >= 20


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_two_signals_in_a_row_stop_cleanly(tmp_path, sig):
    proc, out = start(tmp_path, train={"steps": 4000, "checkpoint_every": 20})
    wait_for_state(proc, out, training)
    proc.send_signal(sig)
    time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert f"received {sig.name} again: ignored" in err
    with SessionReader(out / "session.mcap") as r:
        assert r.complete
        events = [m for _, m in r.json_messages("/events")]
    counts = [e["data"]["count"] for e in events if e["stage"] == "lifecycle"]
    # the second signal is recorded unless it arrived after the recording closed (a loaded host can
    # delay it past a short cleanup); the log above always says it was ignored
    assert counts in ([1], [1, 2]), counts


def test_a_third_signal_forces_the_exit_after_the_arm_stop(tmp_path):
    proc, out = start(tmp_path, train={"steps": 4000, "checkpoint_every": 20})
    wait_for_state(proc, out, training)
    for _ in range(3):
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.005)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "a third time: exiting now" in err
    assert "stop sent" in err  # the arm stop went out before the forced exit


def test_kill9_during_the_initial_views_then_resume_keeps_them(tmp_path):
    proc, out = start(tmp_path, sim={"move_speed_scale": 0.6}, train={"steps": 90},
                      supervisor={"initial_views": 4, "views_to_add": 1, "select_every": 30})
    state = wait_for_state(proc, out, lambda s: s.get("phase") == "initial_views" and len(s["views"]) >= 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    killed = json.loads((out / "state.json").read_text())
    assert killed["phase"] == "initial_views" and not (out / "checkpoints" / "last.pt").exists()
    assert len(killed["views"]) >= len(state["views"])
    res = subprocess.run([sys.executable, "-m", "nbs_edge", "run", "--resume", str(out), "--quiet"],
                         capture_output=True, text=True, env=ENV, timeout=400)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    names = []
    for f in ("session.mcap", "session.resume-1.mcap"):
        with SessionReader(out / f) as r:
            names += [m["name"] for _, m in r.json_messages(VIEWS_TOPIC)]
    assert names[: len(killed["views"])] == killed["views"]  # the recorded ones were kept, not taken again
    assert len(names) == len(set(names)) == 4 + 1
    assert json.loads((out / "metrics.json").read_text())["views"] == 5
