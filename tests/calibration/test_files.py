"""Calibration files: intrinsics with the camera serial, hand-eye referenced by the config, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nbs_edge.calibration import files
from nbs_edge.config import load_config
from nbs_edge.errors import ConfigError, DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera, axis_angle_to_matrix, make_pose

CAM = PinholeCamera(640, 480, 550.5, 551.0, 321.2, 239.1, (-0.1, 0.04, 0.001, -0.0005))


def _write(tmp_path, serial="CAM-1", camera=CAM, name="intr.json"):
    return files.atomic_write_json(tmp_path / name, files.intrinsics_dict(serial, camera, 0.21, 15))


def test_intrinsics_round_trip_and_provenance(tmp_path):
    p = _write(tmp_path)
    data = json.loads(p.read_text())
    assert data["serial"] == "CAM-1" and data["format"] == files.INTRINSICS_FORMAT
    assert {"created_utc", "nbs_edge_version", "git_commit"} <= set(data)
    assert files.intrinsics_for_camera(p, "CAM-1", 640, 480) == CAM
    fe = FisheyeCamera(96, 96, 30.0, 30.0, 48.0, 48.0, (0.01, 0.0, 0.0, 0.0))
    assert files.load_intrinsics(_write(tmp_path, camera=fe, name="fe.json")).camera == fe


def test_a_file_for_another_serial_is_refused_naming_both(tmp_path):
    p = _write(tmp_path, serial="CAM-1")
    with pytest.raises(DataError) as err:
        files.intrinsics_for_camera(p, "CAM-2", 640, 480, "camera 'camera0'")
    assert "'CAM-1'" in str(err.value) and "'CAM-2'" in str(err.value) and str(p) in str(err.value)


@pytest.mark.parametrize(("edit", "needle"), [
    ({"format": "something-else"}, "not an nbs-edge intrinsics file"),
    ({"fx": "big"}, "field 'fx'"),
    ({"dist": [0.1, 0.2, 0.3]}, "field 'dist'"),
    ({"serial": ""}, "field 'serial'"),
    ({"model": "orthographic"}, "field 'model'"),
])
def test_bad_intrinsics_files_name_the_field(tmp_path, edit, needle):
    p = _write(tmp_path)
    p.write_text(json.dumps(json.loads(p.read_text()) | edit))
    with pytest.raises(DataError, match=needle):
        files.load_intrinsics(p)


def test_size_mismatch_is_refused(tmp_path):
    with pytest.raises(DataError, match="calibrated at 640x480"):
        files.intrinsics_for_camera(_write(tmp_path), "CAM-1", 1280, 720)


def test_hand_eye_file_is_read_by_the_config_and_keeps_the_other_tool(tmp_path):
    p = tmp_path / "he.json"
    X = make_pose(axis_angle_to_matrix([0.01, -0.02, 3.1]), [0.001, 0.057, -0.002])
    G = make_pose(np.eye(3), [0.0, 0.0, 0.031])
    files.atomic_write_json(p, files.hand_eye_dict(p, "tactile", G, {"source": "cad"}))
    files.atomic_write_json(p, files.hand_eye_dict(p, "camera", X, {"method": "tsai"}))
    data = json.loads(p.read_text())
    assert data["tactile"]["source"] == "cad" and data["camera"]["method"] == "tsai"
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(f'[hand_eye]\ncalibration_file = "{p}"\n')
    cfg = load_config(cfg_file)
    assert np.allclose(cfg.hand_eye.T_tcp_camera, X) and np.allclose(cfg.hand_eye.T_tcp_tactile, G)
    # the effective config (session folders keep it) loads again with the same values
    from nbs_edge.config import config_to_toml

    again = tmp_path / "again.toml"
    again.write_text(config_to_toml(cfg))
    assert np.allclose(load_config(again).hand_eye.T_tcp_camera, X)


def test_config_refuses_a_conflicting_or_bad_hand_eye_file(tmp_path):
    p = tmp_path / "he.json"
    files.atomic_write_json(p, files.hand_eye_dict(p, "camera", make_pose(np.eye(3), [0.0, 0.05, 0.0]), {}))
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(f'[hand_eye]\ncalibration_file = "{p}"\n'
                        "T_tcp_camera = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n")
    with pytest.raises(ConfigError, match="differs from calibration_file"):
        load_config(cfg_file)
    cfg_file.write_text(f'[hand_eye]\ncalibration_file = "{tmp_path / "missing.json"}"\n')
    with pytest.raises(ConfigError, match="missing.json: hand-eye calibration file not found"):
        load_config(cfg_file)
    p.write_text(json.dumps({"format": files.HAND_EYE_FORMAT, "T_tcp_camera": [[2, 0, 0, 0]] * 4}))
    cfg_file.write_text(f'[hand_eye]\ncalibration_file = "{p}"\n')
    with pytest.raises(ConfigError, match="T_tcp_camera"):
        load_config(cfg_file)


def test_hand_eye_writer_will_not_overwrite_a_foreign_file(tmp_path):
    p = tmp_path / "notes.json"
    p.write_text(json.dumps({"my": "notes"}))
    with pytest.raises(DataError, match="not overwriting"):
        files.hand_eye_dict(p, "camera", np.eye(4), {})
    assert json.loads(p.read_text()) == {"my": "notes"}


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    p = tmp_path / "x.json"
    p.write_text("old")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", boom)
    with pytest.raises(OSError):
        files.atomic_write_bytes(p, b"new")
    assert p.read_text() == "old" and [f.name for f in tmp_path.iterdir()] == ["x.json"]
