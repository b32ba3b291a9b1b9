"""A run whose camera depth is flagged unreliable trains with the Pearson loss by itself and says so in /events."""

from __future__ import annotations

import asyncio
import json

from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config


def test_unreliable_depth_falls_back_with_an_event(tmp_path):
    cfg = tiny_config(camera={"depth_reliable": False},
                      train={"steps": 40, "losses": {"depth_mode": "hybrid", "floater_decay": 0.01}},
                      supervisor={"views_to_add": 1, "select_every": 20})
    out = tmp_path / "s"
    sup = Supervisor(cfg, out, progress=False)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 0, outcome.reason
    assert sup.trainer.cfg.losses.depth_mode == "pearson" and sup.trainer.cfg.losses.floater_decay == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["depth_mode"] == "pearson" and metrics["floater_decay"] == 0
    assert 'depth_mode = "pearson"' in (out / "config.toml").read_text()  # the run folder holds what ran
    with SessionReader(out / "session.mcap") as r:
        events = [m for _, m in r.json_messages("/events") if m["stage"] == "depth_supervision"]
    assert len(events) == 1 and events[0]["kind"] == "fallback"
    assert "camera.depth_reliable = false" in events[0]["message"]
    assert events[0]["data"]["configured"] == "hybrid"
