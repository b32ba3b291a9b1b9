"""Depth supervision at run level: the fallback of an unreliable sensor, the empty-confidence event, and the
config errors of a depth mode whose target the config removes (rc 2 from `nbs-edge run`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.cli.run_cmd import summary_table
from nbs_edge.config import NbsConfig, parse_config
from nbs_edge.errors import ConfigError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.depth_supervision import note_empty_confidence, resolve
from nbs_edge.supervisor.events import EventLog


def _cfg(**losses) -> NbsConfig:
    return parse_config({"train": {"losses": losses}, "camera": {"depth_reliable": False}})


def test_unreliable_depth_falls_back_to_pearson_with_an_event():
    cfg = _cfg(depth_mode="hybrid", depth_weight=0.3, floater_decay=0.01)
    out, event = resolve(cfg)
    assert out.train.losses.depth_mode == "pearson" and out.train.losses.floater_decay == 0.0
    assert out.train.losses.depth_weight is None and out.train.losses.depth_term_weight() == 0.1
    assert cfg.train.losses.depth_mode == "hybrid"  # the given config is left as it was
    assert event is not None and event.kind == "fallback"
    assert "camera.depth_reliable = false" in event.message and "'hybrid'" in event.message
    assert event.data == {"configured": "hybrid", "used": "pearson", "floater_decay_configured": 0.01}
    only_reg, ev = resolve(_cfg(depth_mode="pearson", depth_weight=0.2, floater_decay=0.01))
    assert (only_reg.train.losses.depth_mode, only_reg.train.losses.depth_weight) == ("pearson", 0.2)
    assert only_reg.train.losses.floater_decay == 0.0 and ev is not None


def test_nothing_to_fall_back_from():
    for cfg in (_cfg(depth_mode="pearson", floater_decay=0.0),
                parse_config({"train": {"losses": {"depth_mode": "mse", "floater_decay": 0.0}}})):
        out, event = resolve(cfg)
        assert out is cfg and event is None


def _view(conf):
    cam = PinholeCamera.from_fov(8, 6, 60.0)
    return TrainingView(np.zeros((6, 8, 3), np.float32), cam, np.eye(4), depth=np.ones((6, 8), np.float32),
                        depth_confidence=conf, name="init-003")


def test_an_empty_confidence_map_is_an_event_when_the_losses_use_it():
    hybrid = parse_config({"train": {"losses": {"depth_mode": "hybrid", "floater_decay": 0.0}}}).train.losses
    floater = parse_config({"train": {"losses": {"depth_mode": "pearson", "floater_decay": 0.01}}}).train.losses
    pearson = parse_config({"train": {"losses": {"depth_mode": "pearson", "floater_decay": 0.0}}}).train.losses
    empty, some = np.zeros((6, 8), np.float32), np.zeros((6, 8), np.float32)
    some[2, 3] = 1.0
    for losses, conf, want in ((hybrid, empty, True), (hybrid, None, True), (floater, empty, True),
                               (hybrid, some, False), (pearson, empty, False)):
        events = EventLog()
        assert note_empty_confidence(_view(conf), losses, events) is want
        got = events.of_kind("fallback", "depth_supervision")
        assert len(got) == int(want)
        if want:
            assert "init-003" in got[0].message and got[0].data["view"] == "init-003"


@pytest.mark.parametrize(("extra", "names"), [
    ({"priors": {"alignment": {"per_mask": False}}}, ("train.losses.depth_mode", "priors.alignment.per_mask")),
    ({"camera": {"use_depth": False}}, ("train.losses.depth_mode", "camera.use_depth")),
    ({"priors": {"alignment": {"confidence_sigmas": 0}}}, ("train.losses.depth_mode",
                                                           "priors.alignment.confidence_sigmas")),
])
def test_a_depth_mode_without_its_target_is_a_config_error_naming_both(extra, names):
    with pytest.raises(ConfigError) as exc:
        parse_config({"train": {"losses": {"depth_mode": "hybrid"}}, **extra})
    for n in names:
        assert n in str(exc.value)
    if "confidence_sigmas" not in str(extra):  # mse needs the same target (not the confidence)
        with pytest.raises(ConfigError):
            parse_config({"train": {"losses": {"depth_mode": "mse"}}, **extra})
    # Pearson needs neither; an unreliable sensor falls back by itself instead of failing
    parse_config({"train": {"losses": {"depth_mode": "pearson", "floater_decay": 0.0}}, **extra})
    unreliable = {**extra, "camera": {**extra.get("camera", {}), "depth_reliable": False}}
    parse_config({"train": {"losses": {"depth_mode": "hybrid"}}, **unreliable})


def test_floaters_without_sensor_depth_are_a_config_error():
    with pytest.raises(ConfigError, match="floater_decay.*camera.use_depth"):
        parse_config({"train": {"losses": {"depth_mode": "pearson", "floater_decay": 0.01}},
                      "camera": {"use_depth": False}})


def test_run_exits_2_naming_both_settings(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text('[train.losses]\ndepth_mode = "mse"\n[priors.alignment]\nper_mask = false\n')
    res = CliRunner().invoke(app, ["run", "--mock", "--config", str(bad), "--out", str(tmp_path / "s"), "--quiet"])
    assert res.exit_code == 2, res.output
    assert "train.losses.depth_mode" in res.output and "priors.alignment.per_mask" in res.output
    assert not (tmp_path / "s").exists()


def test_summary_table_prints_the_object_depth_error_in_mm():
    console = Console(width=100, record=True)
    console.print(summary_table(tmp := Path("x"), {
        "psnr": 27.0, "d_abs": 0.016, "d_abs_o": 0.0079, "surface_error_m": 0.0042, "depth_mode": "hybrid"}))
    text = console.export_text()
    assert str(tmp) in text
    assert "D-ABS-O" in text and "7.9 mm" in text and "4.2 mm" in text and "hybrid" in text
    console = Console(width=100, record=True)
    console.print(summary_table(tmp, {"d_abs_o": float("nan")}))
    assert "n/a" in console.export_text()


def test_sensor_depth_off_leaves_the_priors_without_readings():
    from nbs_edge.hal.readings import Provenance, RgbdFrame
    from nbs_edge.supervisor.views import prior_view

    cam = PinholeCamera.from_fov(8, 6, 60.0)
    frame = RgbdFrame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), cam, Provenance("c0", 1, 2, 3),
                      T_base_camera=np.eye(4))
    assert prior_view(frame, 0).has_sensor_depth
    off = prior_view(frame, 0, use_depth=False)
    assert not off.has_sensor_depth and frame.depth.max() == 1.0  # the frame itself is untouched
