"""The camera is where the arm says it is: the Kortex twin backend moves the sim camera (the bug was
that every view came from the start pose), and a camera that lies about its pose fails the run."""

from __future__ import annotations

import asyncio
import re

import numpy as np
import pytest

from nbs_edge.geometry import rotation_angle
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.runtime import Supervisor
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config

KORTEX_TWIN = {"type": "kortex_twin", "id": "gen3", "options": {"twin_port": 0}}


def _views_with_arm_poses(path, arm_id: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(camera pose of each recorded view, the arm's TCP pose recorded after the move that led to it)."""
    with SessionReader(path) as r:
        states = sorted(((s.provenance.t_host_ns, s.T_base_tcp) for s in r.arm_states(arm_id)), key=lambda x: x[0])
        views = list(r.json_messages(VIEWS_TOPIC))
    out = []
    for t, rec in views:
        before = [T for ts, T in states if ts <= t]
        assert before, f"view {rec['name']}: no arm state recorded before it"
        out.append((np.asarray(rec["T_world_camera"]), before[-1]))
    return out


def _spread(poses: list[np.ndarray]) -> float:
    """Mean pairwise distance of the camera positions (m)."""
    p = np.stack([T[:3, 3] for T in poses])
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    return float(d[np.triu_indices(len(p), 1)].mean())


@pytest.fixture(scope="module")
def kortex_and_mock_runs(tmp_path_factory):
    runs = {}
    for name, arm in (("kortex_twin", KORTEX_TWIN), ("mock", {"type": "sim"})):
        cfg = tiny_config(arm=arm, train={"steps": 120}, supervisor={"select_every": 40, "views_to_add": 2})
        out = tmp_path_factory.mktemp(name) / "session"
        outcome = asyncio.run(Supervisor(cfg, out, progress=False).run())
        runs[name] = (cfg, out, outcome)
    return runs


def test_every_view_of_a_kortex_twin_run_is_at_the_arms_pose_times_the_hand_eye(kortex_and_mock_runs):
    cfg, out, outcome = kortex_and_mock_runs["kortex_twin"]
    assert outcome.exit_code == 0, outcome.reason
    T_tcp_camera = np.asarray(cfg.hand_eye.T_tcp_camera)
    pairs = _views_with_arm_poses(out / "session.mcap", cfg.arm.id)
    assert len(pairs) == cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    tol = cfg.supervisor.pose_check
    for T_cam, T_tcp in pairs:
        expected = T_tcp @ T_tcp_camera
        assert np.linalg.norm(T_cam[:3, 3] - expected[:3, 3]) <= tol.tolerance_m
        assert np.degrees(rotation_angle(expected[:3, :3].T @ T_cam[:3, :3])) <= tol.tolerance_deg


def test_kortex_twin_views_spread_like_mock_views(kortex_and_mock_runs):
    spreads = {}
    for name, (cfg, out, outcome) in kortex_and_mock_runs.items():
        assert outcome.exit_code == 0, f"{name}: {outcome.reason}"
        spreads[name] = _spread([T for T, _ in _views_with_arm_poses(out / "session.mcap", cfg.arm.id)])
    # the bug this guards against: every view at the start pose (spread of a few mm, the pose noise)
    assert spreads["kortex_twin"] > 0.1, spreads
    assert spreads["kortex_twin"] > 0.5 * spreads["mock"], spreads


def test_a_camera_that_lies_about_its_pose_fails_the_run_naming_both_poses(tmp_path):
    cfg = tiny_config(camera={"options": {"pose_offset_m": (0.0, 0.1, 0.0)}})
    stops = []

    def hook(sup):
        orig = sup.arm.stop

        async def stop():
            stops.append(True)
            await orig()

        sup.arm.stop = stop

    sup = Supervisor(cfg, tmp_path / "s", progress=False, on_rig=hook)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 1
    assert "PoseMismatchError" in outcome.reason and "camera reports its pose at [" in outcome.reason
    assert "puts it at [" in outcome.reason
    apart = float(re.search(r"([0-9.]+) cm / [0-9.]+ deg apart", outcome.reason).group(1))
    assert 8.0 < apart < 12.0  # the injected 10 cm, give or take the twin's pose noise
    assert stops, "the arm was not stopped"
    failures = sup.events.of_kind("failure", "pose_check")
    assert len(failures) == 1 and {"reported", "expected"} <= set(failures[0].data)
    with SessionReader(tmp_path / "s" / "session.mcap") as r:
        assert r.count(VIEWS_TOPIC) == 0  # nothing from the lying camera joined the recording as a view
        assert any(m["kind"] == "failure" and m["stage"] == "pose_check" for _, m in r.json_messages("/events"))
