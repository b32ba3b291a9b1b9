"""A whole run with touches on the twins (SimArm + SimCamera + SimTactile): touch rounds after the vision phase,
guarded touches that really press the object, every touch recorded (Foxglove types) before it joins training,
training going on during the touch motions, the touch report; a crash after a touch was recorded and a resume
that restores it; the touch-phase policies (bad depth, a silent sensor) and config errors."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nbs_edge import registry
from nbs_edge.errors import ConfigError
from nbs_edge.recording import SessionReader, codec
from nbs_edge.supervisor import touch_stage
from nbs_edge.supervisor.lifecycle import EXIT_CONFIG
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.runtime import Supervisor
from nbs_edge.supervisor.session import TOUCH_VIEWS_TOPIC, tactile_topic
from nbs_edge.supervisor.touch_stage import touch_schedule
from tests.hil.conftest import tiny_config

TOUCHES = {"tactile": {"type": "sim"}, "sim": {"move_speed_scale": 6.0, "tactile": {"fps": 20.0}},
           "supervisor": {"views_to_add": 0, "touches_to_add": 2, "select_touch_every": 60},
           "train": {"steps": 260}, "touch": {"candidates": 4, "sensor_timeout_s": 1.0, "min_opacity": 0.25}}


def touch_config(**sections):
    merged = {k: dict(v) for k, v in TOUCHES.items()}
    for k, v in sections.items():
        merged[k] = {**merged.get(k, {}), **v}
    return tiny_config(**merged)


@pytest.fixture(scope="module")
def touch_run(tmp_path_factory):
    cfg = touch_config()
    out = tmp_path_factory.mktemp("touch") / "session"
    sup = Supervisor(cfg, out, progress=False)
    outcome = asyncio.run(sup.run())
    return cfg, out, sup, outcome


def test_touches_join_training_at_their_rounds(touch_run):
    cfg, out, sup, outcome = touch_run
    assert outcome.exit_code == 0, outcome.reason
    steps = sup.stats.touch_steps
    assert 1 <= len(steps) <= cfg.supervisor.touches_to_add, [e.message for e in sup.events.of_kind("failure")]
    schedule = touch_schedule(cfg)
    assert schedule == [60, 120]
    rounds = [e.data["round"] for e in sup.events.of_kind("touch_added")]
    for step, k in zip(steps, rounds, strict=True):
        assert schedule[k] <= step <= (schedule[k + 1] if k + 1 < len(schedule) else cfg.train.steps)
    touch_views = [v for v in sup.trainer.views if v.depth_only]
    assert [v.name for v in touch_views] == [f"touch-{i:03d}" for i in range(len(steps))]
    assert all(v.image is None and v.valid_mask.any() for v in touch_views)


def test_every_touch_pressed_the_true_surface_and_is_recorded(touch_run):
    cfg, out, sup, _ = touch_run
    sid = cfg.tactile.id
    truth = sup.rig.truth.touch_truth()
    with SessionReader(out / "session.mcap") as r:
        assert r.complete
        schemas = {t.topic: t.schema_name for t in r.topic_info()}
        records = [m for _, m in r.json_messages(TOUCH_VIEWS_TOPIC)]
        rounds = [m for _, m in r.json_messages("/touches")]
        clouds = [codec.decode_point_cloud(m.data)[0] for m in r.messages([tactile_topic(sid, "contact_points")])]
        depth_images = [img for _, img in r.images(tactile_topic(sid, "touch_depth"))]
        frames = list(r.tactile_frames(sid))
    assert schemas[f"/tactile/{sid}/image"] == "foxglove.CompressedImage"
    for name in ("radial_depth", "reference_depth", "touch_depth", "touch_valid"):
        assert schemas[tactile_topic(sid, name)] == "foxglove.RawImage", name
    assert schemas[tactile_topic(sid, "contact_points")] == "foxglove.PointCloud"
    n = len(sup.stats.touch_steps)
    assert len(records) == len(clouds) == len(depth_images) == len(frames) == n
    assert len(rounds) == cfg.supervisor.touches_to_add
    for rd in rounds:
        assert len(rd["scores"]) == len(rd["candidates"]) >= 1 and rd["strategy"] == cfg.touch.strategy
    tree = cKDTree(truth.object_points)
    for rec, cloud, depth in zip(records, clouds, depth_images, strict=True):
        pts = np.stack([cloud[k] for k in ("x", "y", "z")], axis=1)
        assert len(pts) > 20 and np.median(tree.query(pts)[0]) < 1.5e-3  # the gel rests on the true object
        assert rec["deformation_m"] > cfg.touch.contact_threshold
        assert depth.dtype == np.float32 and (depth > 0).sum() > 20


def test_training_went_on_during_the_touch_motions(touch_run):
    _, _, sup, _ = touch_run
    windows = sup.stats.touch_windows
    assert windows
    for step0, step1, cap in windows:  # unless held at the next round's step (this round ran late)
        assert step1 > step0 or step0 >= cap, (step0, step1, cap)
    assert any(step1 > step0 for step0, step1, _ in windows)  # the last round has steps to spare


def test_the_report_shows_the_touches(touch_run):
    _, out, sup, _ = touch_run
    for png in ("touches.png", "touch_depth_error.png"):
        assert (out / "report" / png).stat().st_size > 5000, png
    summary = json.loads((out / "report" / "touches.json").read_text())
    assert summary["touch_steps"] == sup.stats.touch_steps
    assert summary["d_abs_o_before"] > 0 and summary["d_abs_o_after"] > 0
    assert set(summary["surface_err_m"]) == {"before", "after"}


def test_a_touch_recorded_before_a_crash_is_restored_by_resume(tmp_path):
    cfg = touch_config(supervisor={"touches_to_add": 1})
    out = tmp_path / "s"
    real = touch_stage.record_touch

    def crash_after_recording(*a, **k):
        real(*a, **k)
        raise CriticalFailure("injected crash after the touch was recorded")

    touch_stage.record_touch = crash_after_recording
    try:
        first = Supervisor(cfg, out, progress=False)
        outcome = asyncio.run(first.run())
    finally:
        touch_stage.record_touch = real
    assert outcome.exit_code != 0 and "injected crash" in outcome.reason
    assert not any(v.depth_only for v in first.trainer.views)  # recorded, never trained on
    second = Supervisor(cfg, out, resume=True, progress=False)
    outcome = asyncio.run(second.run())
    assert outcome.exit_code == 0, outcome.reason
    resumed = next(e for e in second.events.of_kind("resumed") if e.stage == "session")
    assert resumed.data["recovered_touches"] == 1
    names = [v.name for v in second.trainer.views if v.depth_only]
    assert names == ["touch-000"] and len(second.stats.touch_steps) == 1
    state = json.loads((out / "state.json").read_text())
    assert "touch-000" in state["views"] and state["touch_steps"] == second.stats.touch_steps


def test_no_tactile_sensor_or_depth_model_is_a_config_error_before_anything_moves(tmp_path):
    cfg = touch_config(tactile={"type": "none"})
    outcome = asyncio.run(Supervisor(cfg, tmp_path / "a", progress=False).run())
    assert outcome.exit_code == EXIT_CONFIG and "needs a tactile sensor" in outcome.reason
    real = touch_config()
    rig = registry.build_rig(real)

    class RealRigTruth:  # what a real rig's truth says: no simulated network
        def __getattr__(self, name):
            return getattr(rig.truth, name)

        def tactile_depth(self, sensor):
            return None

    fake = type(rig)(rig.camera, rig.arm, rig.tactile, rig.safety, RealRigTruth())
    with pytest.raises(ConfigError, match="tactile.depth_model_path"):
        touch_stage.touch_depth_model(real, fake)


class PressHook:
    """The twin's depth network, but once the true gel press exceeds ``press_m`` ``on_press(hook, depth)`` decides
    the output (``hook.model.device`` is the SimTactile)."""

    def __init__(self, model, on_press, press_m: float = 1e-3):
        self.model, self.on_press, self.press_m = model, on_press, press_m
        self.needs_reference = model.needs_reference
        self.fired = 0

    def predict(self, frame, reference=None):
        d = self.model.predict(frame, reference)
        truth = self.model.device.ground_truth(frame.provenance.seq)
        gel = self.model.cfg.gel_radius_m
        if truth.contact.any() and gel - float(truth.radial_depth[truth.contact].min()) > self.press_m:
            self.fired += 1
            return self.on_press(self, d)
        return d


def run_with_depth(monkeypatch, tmp_path, on_press, press_m: float = 1e-3, **sections):
    """A one-touch run whose tactile depth model is wrapped by PressHook(on_press, press_m)."""
    from nbs_edge.supervisor import runtime

    real = runtime.touch_depth_model
    hooks = []

    def wrapped(cfg, rig):
        hooks.append(PressHook(real(cfg, rig), on_press, press_m))
        return hooks[-1]

    monkeypatch.setattr(runtime, "touch_depth_model", wrapped)
    cfg = touch_config(**{"supervisor": {"touches_to_add": 1}, "train": {"steps": 100}, **sections})
    sup = Supervisor(cfg, tmp_path / "s", progress=False)
    outcome = asyncio.run(sup.run())
    return sup, outcome, hooks[0]


def test_nan_radial_depth_skips_the_touch_as_an_event(monkeypatch, tmp_path):
    sup, outcome, hook = run_with_depth(monkeypatch, tmp_path, lambda _, d: np.where(d > 0, np.nan, d))
    assert outcome.exit_code == 0, outcome.reason
    assert hook.fired >= 1
    skipped = [e for e in sup.events.of_kind("failure", "touch") if "NaN" in e.message]
    assert skipped and "skipped" in skipped[0].message
    assert not any(v.depth_only for v in sup.trainer.views) and sup.stats.touch_steps == []
    assert not sup.rig.tactile.world.touch().in_contact  # retracted off the object
    with SessionReader(tmp_path / "s" / "session.mcap") as r:
        recorded = [m for _, m in r.json_messages("/events") if m["stage"] == "touch" and "NaN" in m["message"]]
    assert recorded


@pytest.mark.parametrize("policy", ["end_touches", "abort"])
def test_a_tactile_sensor_that_goes_silent_in_contact_stops_the_touch_by_policy(monkeypatch, tmp_path, policy):
    def silence(hook, d):
        hook.model.device.go_silent()
        return d

    # silent from the first frame in contact: a frame already taken must not let the touch complete (at 1 mm of
    # press the capture frame itself could be the one measured, and the touch would land before the silence)
    sup, outcome, hook = run_with_depth(monkeypatch, tmp_path, silence, press_m=0.0,
                                        supervisor={"touches_to_add": 2, "touch_failure": policy})
    assert hook.fired >= 1
    failures = [e for e in sup.events.of_kind("failure", "touch") if "no frame" in e.message]
    assert failures, [e.message for e in sup.events.all()]
    assert sup.stats.touch_steps == []
    assert not sup.rig.tactile.world.touch().in_contact  # the arm stopped and went back off the object
    if policy == "abort":
        assert outcome.exit_code == 1 and "no frame" in outcome.reason
    else:
        assert outcome.exit_code == 0, outcome.reason
        assert "touch phase ended" in failures[0].message
        assert sup.events.of_kind("skipped", "touch")  # the second round did not touch
