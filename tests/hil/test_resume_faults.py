"""Resume after what goes wrong: a damaged checkpoint (prev.pt), an empty continuation file left by a
full disk, a stale schedule, too little disk to start, and credentials that never reach the run folder."""

from __future__ import annotations

import asyncio
import hashlib
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.config import config_to_toml
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.runtime import Supervisor
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config

runner = CliRunner()
SCHEDULE = {"train": {"steps": 120, "checkpoint_every": 20}, "supervisor": {"select_every": 40, "views_to_add": 2}}


def _stopping_after_round(k_stop: int):
    """An on_rig hook: the run fails (as a crash would) when selection round ``k_stop`` starts."""

    def hook(sup):
        orig = sup._acquisition_round

        async def round_(k):
            if k >= k_stop:
                raise CriticalFailure("injected crash")
            await orig(k)

        sup._acquisition_round = round_

    return hook


def unfinished_session(folder: Path, config_file: Path | None = None, **sections) -> Path:
    cfg = tiny_config(**{**SCHEDULE, **sections})
    sup = Supervisor(cfg, folder, progress=False, on_rig=_stopping_after_round(1), config_source=config_file)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 1 and "injected crash" in outcome.reason
    state = json.loads((folder / "state.json").read_text())
    assert state["finished"] is False and len(state["view_steps"]) == 1
    return folder


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _resume(folder: Path, env: dict | None = None):
    return runner.invoke(app, ["run", "--resume", str(folder), "--quiet"], env=env)


@pytest.fixture
def session(tmp_path) -> Path:
    return unfinished_session(tmp_path / "s")


def test_a_damaged_last_checkpoint_falls_back_to_prev_and_says_so(session):
    last = session / "checkpoints" / "last.pt"
    assert (session / "checkpoints" / "prev.pt").is_file()
    with open(last, "r+b") as f:
        f.truncate(last.stat().st_size // 2)
    res = _resume(session)
    assert res.exit_code == 0, res.output
    with SessionReader(session / "session.resume-1.mcap") as r:
        events = [m for _, m in r.json_messages("/events")]
    assert any(e["kind"] == "fallback" and "last.pt is damaged" in e["message"] for e in events)
    assert any("resumed from prev.pt" in e["message"] for e in events)
    metrics = json.loads((session / "metrics.json").read_text())
    assert metrics["views"] == 3 + 2 and metrics["steps"] == 120 and metrics["gaussians"] > 0


def test_a_failed_restore_leaves_every_file_as_it_was(session):
    for name in ("last.pt", "prev.pt"):
        p = session / "checkpoints" / name
        with open(p, "r+b") as f:
            f.truncate(1000)
    before = _digests(session)
    res = _resume(session)
    assert res.exit_code == 1 and "no usable checkpoint" in res.output
    assert _digests(session) == before  # no empty model saved, no state rewritten, no continuation file
    assert _resume(session).exit_code == 1  # and a second try fails the same way, not "completed"


def test_an_empty_continuation_file_is_reused_and_the_schedule_is_not_repeated(session):
    (session / "session.resume-1.mcap").write_bytes(b"")  # what a resume that hit a full disk left behind
    res = _resume(session)
    assert res.exit_code == 0, res.output
    assert not (session / "session.resume-2.mcap").exists()
    names = []
    for f in ("session.mcap", "session.resume-1.mcap"):
        with SessionReader(session / f) as r:
            names += [m["name"] for _, m in r.json_messages(VIEWS_TOPIC)]
    assert len(names) == len(set(names)) == 3 + 2  # exactly the configured views, none added twice
    assert json.loads((session / "metrics.json").read_text())["views"] == 5


def test_too_little_disk_refuses_to_start_before_anything_moves(tmp_path):
    cfg = tiny_config(recording={"free_space_margin_mb": 1e7})  # 10 TB of margin
    sup = Supervisor(cfg, tmp_path / "s", progress=False)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 1 and "StorageFullError" in outcome.reason and "bytes" in outcome.reason
    assert sup.trainer is None and not (tmp_path / "s" / "session.mcap").exists()


def test_credentials_never_reach_the_run_folder_and_resume_takes_them_from_the_original_config(tmp_path, monkeypatch):
    from nbs_edge.sims.kortex_server import KortexTwinThread
    from nbs_edge.sims.kortex_twin_arm import TwinArm

    monkeypatch.delenv("NBS_KORTEX_USERNAME", raising=False)
    monkeypatch.delenv("NBS_KORTEX_PASSWORD", raising=False)
    user, password = "resume-user", "s3cret-Resume-pw"
    twin = KortexTwinThread(host="127.0.0.1", port=0, username=user, password=password, arm=TwinArm())
    server = twin.start()
    try:
        # the real client on a standalone twin that checks this pair; that twin moves no sim camera, so the
        # pose check (which would rightly fail the run) is off here: this test is about the credentials
        arm = {"type": "kortex", "id": "gen3", "port": server.port, "username": user, "password": password}
        sup = {**SCHEDULE["supervisor"], "pose_check": {"enabled": False}}
        config_file = tmp_path / "robot.toml"
        cfg = tiny_config(**{**SCHEDULE, "supervisor": sup}, arm=arm)
        config_file.write_text(config_to_toml(cfg).replace('username = "**********"', f'username = "{user}"')
                               .replace('password = "**********"', f'password = "{password}"'))
        folder = unfinished_session(tmp_path / "s", config_file, arm=arm, supervisor=sup)
        for path in folder.rglob("*"):
            if path.is_file():
                assert password.encode() not in path.read_bytes(), f"{path} holds the password"
        res = _resume(folder)
        assert res.exit_code == 0, res.output
        config_file.unlink()  # without the original file and the environment, resume says what is missing
        (folder / "state.json").write_text(json.dumps({**json.loads((folder / "state.json").read_text()),
                                                       "finished": False}))
        res = _resume(folder)
        assert res.exit_code != 0 and "credentials missing" in res.output
    finally:
        twin.stop()
