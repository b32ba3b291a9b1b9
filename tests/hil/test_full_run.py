"""A whole `nbs-edge run` against the sim twins: views at the configured steps, feasible poses,
training that keeps stepping while the arm moves, budgets recorded, a complete and valid MCAP."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
import torch

from nbs_edge.planning.kinematics import Gen3Kinematics
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.runtime import Supervisor
from nbs_edge.supervisor.session import VIEWS_TOPIC
from tests.hil.conftest import tiny_config


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    cfg = tiny_config()
    out = tmp_path_factory.mktemp("run") / "session"
    sup = Supervisor(cfg, out, progress=False)
    outcome = asyncio.run(sup.run())
    return cfg, out, sup, outcome


def test_run_completes_with_report(finished_run):
    cfg, out, sup, outcome = finished_run
    assert outcome.exit_code == 0, outcome.reason
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("psnr", "ssim", "d_abs", "d_abs_o", "views", "steps", "initial_psnr", "surface_error_m",
                "surface_to_model_m", "model_to_surface_m", "depth_mode"):
        assert key in metrics
    assert metrics["depth_mode"] == cfg.train.losses.depth_mode
    # the geometry of a tiny run is poor, but measured: centimetres, not NaN or metres
    assert 0 < metrics["surface_to_model_m"] < 0.2 and np.isfinite(metrics["d_abs_o"])
    assert metrics["views"] == cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    assert metrics["steps"] == cfg.train.steps
    assert np.isfinite(metrics["psnr"]) and np.isfinite(metrics["initial_psnr"])
    for png in ("training_curves.png", "views_on_sphere.png", "renders_vs_gt.png"):
        assert (out / "report" / png).stat().st_size > 5000
    assert (out / "model.ply").stat().st_size > 1000
    assert (out / "checkpoints" / "last.pt").is_file()


def test_views_added_at_the_configured_steps(finished_run):
    cfg, _, sup, _ = finished_run
    every = cfg.supervisor.select_every
    expected = [every * (k + 1) for k in range(cfg.supervisor.views_to_add)]
    # a view joins training at (or just after, while it was being acquired) its selection step
    for got, want in zip(sup.stats.view_steps, expected, strict=True):
        assert want <= got <= want + every


def test_training_never_stalled_during_moves(finished_run):
    _, _, sup, _ = finished_run
    nbv_moves = sup.stats.move_windows[-2:]  # the moves of the acquisition rounds (training already running)
    assert len(nbv_moves) == 2
    for step0, step1, cap in nbv_moves:
        # steps advanced while the arm moved, unless training was held at the schedule's cap (the next
        # selection point) because this acquisition ran late
        assert step1 > step0 or step0 >= cap, f"training stalled during a move ({step0} -> {step1}, cap {cap})"
    assert any(step1 > step0 for step0, step1, _ in nbv_moves)


def test_every_view_from_a_feasible_pose(finished_run):
    cfg, out, _, _ = finished_run
    kin = Gen3Kinematics.from_config(cfg)
    lo, hi = kin.joint_limits[:, 0], kin.joint_limits[:, 1]
    with SessionReader(out / "session.mcap") as r:
        states = list(r.arm_states(cfg.arm.id))
    assert len(states) >= cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    for s in states:
        q = s.joint_positions
        assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
        T = kin.fk(q[None])[0]
        assert np.allclose(T[:3, 3], s.T_base_tcp[:3, 3], atol=2e-3)
        assert T[2, 3] > cfg.planning.table_height_m


def test_recording_is_complete_and_valid(finished_run):
    cfg, out, sup, _ = finished_run
    with SessionReader(out / "session.mcap") as r:
        assert r.complete and r.lost_bytes == 0
        topics = set(r.topics())
        cam = cfg.camera.id
        for t in (f"/camera/{cam}/color", f"/camera/{cam}/depth", "/tf", f"/arm/{cfg.arm.id}/joint_states",
                  "/events", "/selection", "/metrics", VIEWS_TOPIC, f"/priors/{cam}/depth"):
            assert t in topics, t
        views = [m for _, m in r.json_messages(VIEWS_TOPIC)]
        selections = [m for _, m in r.json_messages("/selection")]
    assert len(views) == cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    assert len(selections) == cfg.supervisor.views_to_add
    for sel in selections:
        assert len(sel["scores"]) == len(sel["candidates"]) >= 1
        assert sel["n_scored"] >= 1 and sel["best"] is not None
        scored = [x for x in sel["unseen_share"] if x is not None]  # fisher-depth: the 1/lambda share, reported
        assert len(sel["unseen_share"]) == len(sel["candidates"]) and scored and all(0 <= x <= 1 for x in scored)
        assert set(sel["lambda_dominated"]) == {i for i, x in enumerate(sel["unseen_share"]) if x is not None and x > 0.5}


def test_recorded_views_carry_their_depth_confidence(finished_run):
    cfg, out, sup, _ = finished_run
    from nbs_edge.supervisor.session import recorded_views

    rec = {r.view.name: r.view for r in recorded_views(out / "session.mcap", cfg.camera.id)}
    trained = {v.name: v for v in sup.trainer.views}
    assert set(rec) == set(trained)
    for name, v in trained.items():
        assert v.depth_confidence is not None and float(v.depth_confidence.mean()) > 0.2, name
        assert torch.equal(rec[name].depth_confidence, v.depth_confidence), name


def test_budgets_are_recorded_as_events(tmp_path):
    # a selection budget far too small for even one candidate: anytime selection still returns a view,
    # and the overrun is recorded with stage, budget and actual time
    cfg = tiny_config(supervisor={"views_to_add": 1, "budgets": {"selection_budget_s": 1e-4,
                                                                 "step_soft_budget_s": 5.0}},
                      train={"steps": 60})
    sup = Supervisor(cfg, tmp_path / "s", progress=False)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 0, outcome.reason
    over = sup.events.of_kind("overrun", "selection")
    assert over and over[0].data["budget_s"] == 1e-4 and over[0].data["actual_s"] > 1e-4
    with SessionReader(tmp_path / "s" / "session.mcap") as r:
        recorded = [m for _, m in r.json_messages("/events") if m["kind"] == "overrun"]
    assert any(m["stage"] == "selection" for m in recorded)
