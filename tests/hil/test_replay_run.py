"""`nbs-edge run --replay`: a recorded capture acts as the robot; views come from its recorded poses."""

from __future__ import annotations

import asyncio

import numpy as np

from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config


def test_replay_run_uses_recorded_poses(tmp_path):
    from nbs_edge.sims.capture import write_capture

    capture = tmp_path / "capture.mcap"
    base = tiny_config()
    write_capture(base, capture, n_views=10, n_eval=3, progress=False)
    cfg = tiny_config(camera={"type": "mcap_replay", "replay_file": str(capture), "options": {"as_fast_as_possible": True}},
                      arm={"type": "mcap_replay", "replay_file": str(capture)},
                      train={"steps": 60}, supervisor={"select_every": 20, "views_to_add": 2})
    sup = Supervisor(cfg, tmp_path / "s", progress=False)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 0, outcome.reason
    with SessionReader(capture) as r:
        recorded = np.stack([p.T[:3, 3] for p in r.camera_poses(cfg.camera.id)])
    views = sup.trainer.views
    assert len(views) == 5
    for v in views:  # every training view sits at a recorded camera pose
        assert np.min(np.linalg.norm(recorded - v.T_world_camera[:3, 3], axis=1)) < 0.01
    assert len({v.name for v in views}) == 5
    assert sup.metrics["heldout_views"] == 3 and np.isfinite(sup.metrics["psnr"])
