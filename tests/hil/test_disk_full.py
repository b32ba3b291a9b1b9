"""A disk that fills during a run: the arm is stopped, what was recorded stays readable, exit non-zero with the reason."""

from __future__ import annotations

import asyncio
import errno

from nbs_edge.recording import SessionReader, SessionWriter
from nbs_edge.supervisor.runtime import Supervisor
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config


def test_disk_full_stops_arm_and_keeps_recording_readable(tmp_path, monkeypatch):
    cfg = tiny_config(supervisor={"views_to_add": 2})
    calls = {"images": 0, "stops": 0}
    real_write_image = SessionWriter.write_image

    def filling_disk(self, *args, **kwargs):
        calls["images"] += 1
        # the initial views' priors (depth, depth_global, object_mask, depth_confidence) fit; then the disk is full
        if calls["images"] > cfg.supervisor.initial_views * 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write_image(self, *args, **kwargs)

    monkeypatch.setattr(SessionWriter, "write_image", filling_disk)

    def hook(sup):
        orig = sup.arm.stop

        async def stop():
            calls["stops"] += 1
            await orig()

        sup.arm.stop = stop

    sup = Supervisor(cfg, tmp_path / "s", progress=False, on_rig=hook)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code != 0
    assert "No space left on device" in outcome.reason
    assert calls["stops"] >= 1
    with SessionReader(tmp_path / "s" / "session.mcap") as r:  # readable, initial views intact
        names = [m["name"] for _, m in r.json_messages(VIEWS_TOPIC)]
    assert names[: cfg.supervisor.initial_views] == [f"init-{i:03d}" for i in range(cfg.supervisor.initial_views)]
