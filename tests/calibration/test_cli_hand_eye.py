"""`nbs-edge calibrate hand-eye --mock` against the twin's true T_tcp_camera (realtime moves, progress per pose,
the 2-minute budget), its recording re-solved offline with `--from`, and a degenerate recording refused."""

from __future__ import annotations

import json
import time

import numpy as np

from nbs_edge.config import load_config
from nbs_edge.geometry import axis_angle_to_matrix, make_pose
from tests.calibration.cli_utils import calibrate, example_config


def test_hand_eye_mock_then_offline_from_its_recording(tmp_path):
    cfg = example_config(tmp_path, camera={"width": 320, "height": 240})  # realtime moves at 4x, as the example
    out, rec = tmp_path / "he.json", tmp_path / "he.mcap"
    t0 = time.monotonic()
    res, js = calibrate("hand-eye", "--mock", "-c", cfg, "--out", out, "--record", rec, "--json")
    took = time.monotonic() - t0
    assert res.exit_code == 0, res.output
    assert took < 120.0  # the budget for `calibrate hand-eye --mock` (loaded 2-core machine)
    assert "hand-eye: pose-" in res.stderr and "14/14" in res.stderr  # the progress bar, per pose
    assert js["poses"] >= 12 and js["written"]
    assert js["truth"]["error_mm"] < 2.0 and js["truth"]["error_deg"] < 0.3
    assert set(js) >= {"method", "translation_m", "rotation_quat_xyzw", "consistency_mm", "consistency_deg"}
    T = np.asarray(json.loads(out.read_text())["T_tcp_camera"])
    assert np.allclose(T[:3, 3], js["translation_m"])
    # the config references the file: the runtime's hand-eye is the calibrated one
    ref = tmp_path / "uses.toml"
    ref.write_text(f'[hand_eye]\ncalibration_file = "{out}"\n')
    assert np.allclose(load_config(ref).hand_eye.T_tcp_camera, T)
    # offline: the same solve from the recording
    res, off = calibrate("hand-eye", "--from", rec, "-c", cfg, "--board", _board(tmp_path), "--out",
                         tmp_path / "off.json", "--json")
    assert res.exit_code == 0, res.output
    assert off["poses"] == js["poses"] and off["method"] == js["method"]
    assert np.allclose(off["translation_m"], js["translation_m"], atol=1e-9)


def _board(tmp_path):
    from nbs_edge.calibration.board import BoardSpec

    p = tmp_path / "board.toml"
    p.write_text(BoardSpec().to_toml())
    return p


def test_a_recording_that_turns_about_one_axis_is_refused_before_solving(tmp_path):
    from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
    from nbs_edge.recording import SessionWriter
    from nbs_edge.sims.world import SimWorld
    from tests.calibration.conftest import calib_config

    cfg = calib_config(320, 240)
    world = SimWorld(cfg)
    c = world.scene.object_center
    X = np.asarray(cfg.hand_eye.T_tcp_camera)
    above = make_pose(axis_angle_to_matrix([np.pi, 0.0, 0.0]), c + [0.0, 0.0, 0.4])  # camera looking down
    rec = tmp_path / "spin.mcap"
    with SessionWriter(rec) as w:
        for i, deg in enumerate([0, 15, 30, 45, 60, 75]):  # turning about the optical axis only
            T_cam = above @ make_pose(axis_angle_to_matrix([0.0, 0.0, np.radians(deg)]), np.zeros(3))
            T_tcp = T_cam @ np.linalg.inv(X)
            world.set_tcp_pose(T_tcp)
            w.write_arm_state(ArmState(np.zeros(7), T_tcp, ArmMode.IDLE, Provenance.now("arm0", i)))
            w.write_rgbd(world.camera_view(i).frame)
    out = tmp_path / "he.json"
    res, _ = calibrate("hand-eye", "--from", rec, "--board", _board(tmp_path), "--out", out)
    assert res.exit_code == 2
    assert "degenerate pose set" in res.stderr and "about one axis" in res.stderr
    assert not out.exists() and not out.with_suffix(".png").exists()
