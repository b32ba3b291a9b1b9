"""The Kortex cyclic (UDP) session lost mid-run, against the kortex_twin backend: re-opened with an
event when the controller lets it, else the arm is stopped and the run fails with a clear error."""

from __future__ import annotations

import asyncio

from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config

ARM = {"type": "kortex_twin", "id": "gen3", "options": {"twin_port": 0}}


def _run(tmp_path, refuse_reopen: bool):
    cfg = tiny_config(arm=ARM, train={"steps": 120}, supervisor={"select_every": 40, "views_to_add": 2})
    stops = []

    def hook(sup):
        arm = sup.arm
        orig_round, orig_stop = sup._acquisition_round, arm.stop

        async def round_(k):
            if k == 0:  # the controller drops the cyclic session (its session timeout, a network blip)
                server = arm.twin.server
                server.faults.ignore_udp_create_session = refuse_reopen
                arm.twin.call(server.expire_cyclic_sessions)
                await asyncio.sleep(1.5)
            await orig_round(k)

        async def stop():
            stops.append(True)
            await orig_stop()

        sup._acquisition_round, arm.stop = round_, stop

    sup = Supervisor(cfg, tmp_path / "s", progress=False, on_rig=hook)
    return sup, asyncio.run(sup.run()), stops


def test_a_lost_cyclic_session_is_reopened_and_recorded(tmp_path):
    sup, outcome, _ = _run(tmp_path, refuse_reopen=False)
    assert outcome.exit_code == 0, outcome.reason
    kinds = [e.kind for e in sup.events.all() if e.stage == "arm:gen3"]
    assert "cyclic_session_lost" in kinds and "cyclic_session_reopened" in kinds
    assert "cyclic_session_failed" not in kinds


def test_a_cyclic_session_that_cannot_reopen_stops_the_arm_and_fails_the_run(tmp_path):
    sup, outcome, stops = _run(tmp_path, refuse_reopen=True)
    assert outcome.exit_code == 1
    assert "cyclic feedback lost" in outcome.reason
    assert stops, "the arm was not stopped"
    assert sup.events.of_kind("cyclic_session_failed", "arm:gen3")
