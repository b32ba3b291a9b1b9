"""Captures: topics, ground truth kept apart, replay gives the live sim's frames, CLI and cache."""

from __future__ import annotations

import asyncio
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from nbs_edge.errors import DataError
from nbs_edge.recording import topics
from nbs_edge.recording.reader import SessionReader
from nbs_edge.sims.capture import default_capture, view_truth_from_capture, write_capture
from nbs_edge.sims.cli import app
from nbs_edge.sims.devices import SimArm, SimWorld
from nbs_edge.sims.replay import McapReplayArm, McapReplayCamera
from nbs_edge.sims.sensors import SimMaskGenerator, SimMonoDepth
from tests.sims.conftest import fast_cfg, kinematics

N_TRAIN, N_EVAL = 3, 2


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    cfg = fast_cfg()
    path = tmp_path_factory.mktemp("cap") / "bunny.mcap"
    summary = write_capture(cfg, path, N_TRAIN, N_EVAL, scene="bunny", seed=4, progress=False,
                            kinematics=kinematics())
    cfg.scene.seed = 4
    return cfg, summary


def test_capture_topics_and_ground_truth_are_separate(capture):
    cfg, summary = capture
    with SessionReader(summary.path) as r:
        assert r.complete
        names = set(r.topics())
        for t in ("/camera/camera0/color", "/camera/camera0/depth", "/camera/camera0/calibration", "/tf",
                  "/arm/arm0/joint_states", "/gt/camera/camera0/color", "/gt/camera/camera0/depth",
                  "/gt/camera/camera0/instances", "/gt/camera/camera0/object_mask", "/gt/tf",
                  "/gt/eval/camera/camera0/color", "/gt/eval/camera/camera0/depth", "/gt/views"):
            assert t in names, t
        training = [t for t in names if not topics.is_ground_truth(t)]
        assert all("eval" not in t for t in training)
        assert r.count("/camera/camera0/color") == N_TRAIN
        assert r.count("/gt/eval/camera/camera0/color") == N_EVAL
        assert r.metadata()["sim_capture"]["scene"] == "bunny"
        gt = list(r.rgbd_frames("camera0", "/gt"))
        assert all(f.T_base_camera is not None for f in gt)
        for f in gt:  # training views look at the object on the paper's sphere
            d = np.linalg.norm(f.T_base_camera[:3, 3] - np.asarray(cfg.scene.object_center))
            assert 0.29 < d < 0.51


def test_replayed_frames_equal_the_live_sim(capture):
    cfg, summary = capture
    world = SimWorld(cfg)
    with SessionReader(summary.path) as r:
        recorded = list(r.rgbd_frames("camera0"))
        truth = list(r.rgbd_frames("camera0", "/gt"))
        states = list(r.arm_states("arm0"))
    assert len(recorded) == N_TRAIN
    arm = SimArm(world, kinematics(), realtime=False)
    for i, (frame, gt, state) in enumerate(zip(recorded, truth, states, strict=True)):
        arm._set_q(state.joint_positions)  # the live twin at the recorded joints
        live = world.camera_view(i)
        assert np.array_equal(frame.color, live.frame.color)
        assert np.array_equal(frame.depth, live.frame.depth)
        assert np.allclose(frame.T_base_camera, live.frame.T_base_camera, atol=1e-12)
        assert np.array_equal(gt.depth, live.truth.depth)
        assert np.array_equal(gt.color, live.truth.color)
        assert np.allclose(gt.T_base_camera, live.T_base_camera_true, atol=1e-9)


def test_replay_twins_serve_the_view_the_arm_moved_to(capture):
    cfg, summary = capture
    world = SimWorld(cfg)

    async def scenario():
        ctx: dict = {}
        arm = McapReplayArm.open(summary.path, context=ctx, as_fast_as_possible=True)
        cam = McapReplayCamera.open(summary.path, context=ctx, as_fast_as_possible=True)
        async with arm, cam:
            target = arm.recorded_states[1].T_base_tcp
            await arm.move_to_pose(target, timeout=5.0)
            return await cam.read(5.0)

    frame = asyncio.run(scenario())
    live = world.camera_view(1, _true_pose(summary.path, 1))
    assert np.array_equal(frame.color, live.frame.color) and np.array_equal(frame.depth, live.frame.depth)


def _true_pose(path, seq):
    with SessionReader(path) as r:
        return next(f.T_base_camera for f in r.rgbd_frames("camera0", "/gt") if f.provenance.seq == seq)


def test_prior_simulators_reproduce_from_the_recorded_ground_truth(capture):
    cfg, summary = capture
    world = SimWorld(cfg)
    live = world.camera_view(2, _true_pose(summary.path, 2))
    with SessionReader(summary.path) as r:
        vt = view_truth_from_capture(r, "camera0", 2)
        ev = view_truth_from_capture(r, "camera0", N_TRAIN, split="eval")
        t2 = next(f.provenance.t_host_ns for f in r.rgbd_frames("camera0") if f.provenance.seq == 2)
        by_time = view_truth_from_capture(r, "camera0", t_ns=t2)  # how a replayed frame names its view
        with pytest.raises(DataError, match="no view"):
            view_truth_from_capture(r, "camera0", 99)
    assert by_time.seed == vt.seed and np.array_equal(by_time.depth, vt.depth)
    assert vt.seed == live.view.seed and np.array_equal(vt.instances, live.view.instances)
    mono = SimMonoDepth(cfg.sim.mono)
    assert np.array_equal(mono.predict(None, vt), mono.predict(None, live.view))
    masks = SimMaskGenerator(cfg.sim.masks)
    assert all(np.array_equal(a, b) for a, b in zip(masks.generate(None, vt), masks.generate(None, live.view),
                                                   strict=True))
    assert ev.object_mask.any()


def test_cli_capture_and_bad_input(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["capture", "--scene", "teapot", "--out", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "bunny" in res.output and "mirror-like" in res.output
    res = runner.invoke(app, ["capture", "--size", "160by120", "--out", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "WIDTHxHEIGHT" in res.output
    out = tmp_path / "small.mcap"
    res = runner.invoke(app, ["capture", "--scene", "procedural", "--views", "2", "--eval-views", "1",
                              "--size", "48x36", "--seed", "3", "--out", str(out), "-q",
                              "--preview", str(tmp_path / "sheet.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with SessionReader(out) as r:
        f = next(r.rgbd_frames("camera0"))
        assert f.color.shape == (36, 48, 3) and r.count("/gt/eval/camera/camera0/color") == 1


def test_default_capture_is_made_once_and_cached():
    cfg = fast_cfg()
    cfg.camera.width, cfg.camera.height = 40, 30
    p1 = default_capture(cfg, n_views=2, n_eval=1, progress=False, kinematics=kinematics())
    stamp = os.stat(p1).st_mtime_ns
    p2 = default_capture(cfg, n_views=2, n_eval=1, progress=False, kinematics=kinematics())
    assert p1 == p2 and os.stat(p2).st_mtime_ns == stamp
    assert str(p1).startswith(os.environ["NBS_EDGE_CACHE"])
    cfg.scene.seed = 9
    assert default_capture(cfg, n_views=2, n_eval=1, progress=False, kinematics=kinematics()) != p1
