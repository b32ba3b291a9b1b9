"""`nbs-edge calibrate` on recorded inputs and the tactile twin: figures and JSON shapes, and every bad input
ending in a clear error with nothing written."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.drivers.densetact import DenseTactCalibration
from tests.calibration.cli_utils import calibrate, example_config
from tests.calibration.conftest import rendered


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """The twin's 320x240 views as PNGs plus two without a board."""
    d = tmp_path_factory.mktemp("views")
    s = rendered("intrinsics", 14)
    for name, img in s.named():
        cv2.imwrite(str(d / f"{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "empty-table.jpg"), np.full((240, 320, 3), 90, np.uint8))
    (d / "broken.png").write_bytes(b"not a png")
    board = d.parent / "board.toml"
    board.write_text(BoardSpec().to_toml())
    return d, board, s.world.camera


def test_board_command_writes_the_three_files(tmp_path):
    res, js = calibrate("board", "--out", tmp_path / "b", "--squares-x", "6", "--square-mm", "35",
                        "--marker-mm", "26", "--json")
    assert res.exit_code == 0, res.output
    assert {js["png"], js["pdf"], js["toml"]} == {str(tmp_path / "b" / f"board.{e}") for e in ("png", "pdf", "toml")}
    assert BoardSpec.load(js["toml"]).to_dict() == {"squares_x": 6, "squares_y": 5, "square_m": 0.035,
                                                    "marker_m": 0.026, "dictionary": "DICT_5X5_100"}
    res, _ = calibrate("board", "--out", tmp_path / "c", "--dictionary", "DICT_NOPE")
    assert res.exit_code == 2 and "DICT_NOPE" in res.stderr and not (tmp_path / "c").exists()


def test_intrinsics_from_a_folder_names_the_skipped_views(folder, tmp_path):
    d, board, truth = folder
    out = tmp_path / "i.json"
    res, js = calibrate("intrinsics", "--from", d, "--board", board, "--serial", "CAM-9", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    assert set(js) >= {"rms_px", "views_used", "fx", "fy", "cx", "cy"}
    assert sorted(js["skipped"]) == ["broken.png", "empty-table.jpg"] and js["views_used"] == 14
    assert abs(js["fx"] / truth.fx - 1) < 0.005 and abs(js["cx"] - truth.cx) < 3 and js["rms_px"] < 0.5
    assert "truth" not in js  # recorded input: no twin, no truth
    assert json.loads(out.read_text())["serial"] == "CAM-9"


def test_too_few_views_fail_naming_them_and_write_nothing(folder, tmp_path):
    d, board, _ = folder
    few = tmp_path / "few"
    few.mkdir()
    for f in sorted(d.iterdir())[:2] + [d / "empty-table.jpg", d / "broken.png"]:
        (few / f.name).write_bytes(f.read_bytes())
    out = tmp_path / "i.json"
    res, _ = calibrate("intrinsics", "--from", few, "--board", board, "--serial", "X", "--out", out)
    assert res.exit_code == 2
    for name in ("empty-table.jpg", "broken.png", "need at least 6"):
        assert name in res.stderr
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_a_board_spec_that_does_not_match_is_named_and_nothing_is_written(folder, tmp_path):
    d, _, _ = folder
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(BoardSpec(8, 6).to_toml())
    out = tmp_path / "i.json"
    res, _ = calibrate("intrinsics", "--from", d, "--board", wrong, "--serial", "X", "--out", out)
    assert res.exit_code == 2 and str(wrong) in res.stderr and "layout" in res.stderr
    assert not out.exists()


def test_over_the_rms_threshold_reports_but_writes_only_with_force(folder, tmp_path):
    d, board, _ = folder
    out = tmp_path / "i.json"
    res, js = calibrate("intrinsics", "--from", d, "--board", board, "--serial", "X", "--out", out,
                        "--max-rms", "0.001", "--json")
    assert res.exit_code == 1 and js is not None and not js["written"] and js["rms_px"] > 0.001
    assert "pose-00" in res.stderr  # the per-view report is printed anyway (stderr: stdout holds the JSON)
    assert not out.exists() and not out.with_suffix(".png").exists()
    res, js = calibrate("intrinsics", "--from", d, "--board", board, "--serial", "X", "--out", out,
                        "--max-rms", "0.001", "--force", "--json")
    assert res.exit_code == 0 and js["written"] and out.is_file()


def test_intrinsics_needs_a_serial_for_recorded_frames(folder, tmp_path):
    d, board, _ = folder
    res, _ = calibrate("intrinsics", "--from", d, "--board", board, "--out", tmp_path / "i.json")
    assert res.exit_code == 2 and "serial" in res.stderr and not (tmp_path / "i.json").exists()


def test_tactile_mock_finds_the_gel_and_writes_the_driver_file(tmp_path):
    cfg = example_config(tmp_path)
    out = tmp_path / "dt.json"
    res, js = calibrate("tactile", "--mock", "-c", cfg, "--frames", "3", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    t = js["truth"]
    assert np.hypot(*(np.asarray(js["center_px"]) - t["center_px"])) < 2.0 and abs(js["radius_px"] - t["radius_px"]) < 2
    cal = DenseTactCalibration.load(out)
    assert cal.radius == pytest.approx(js["radius_px"]) and cal.crop_size == js["crop_size"]
    ref = cv2.imread(str(tmp_path / json.loads(out.read_text())["reference_image"]))
    assert ref.shape == (cal.crop_size, cal.crop_size, 3) and not ref[~cal.mask()].any()


def test_tactile_tool_writes_the_cad_transform_beside_the_camera(tmp_path):
    out = tmp_path / "he.json"
    res, js = calibrate("hand-eye", "--tool", "tactile", "--cad", "0 0 0.031 0 0 0 1", "--mock", "--out", out,
                        "--json")
    assert res.exit_code == 0, res.output
    assert js["translation_m"] == [0.0, 0.0, 0.031] and js["truth"]["translation_m"] == [0.0, 0.0, 0.03]
    assert json.loads(out.read_text())["T_tcp_tactile"][2][3] == 0.031
    res, _ = calibrate("hand-eye", "--tool", "tactile", "--out", tmp_path / "x.json")
    assert res.exit_code == 2 and "--cad" in res.stderr and not (tmp_path / "x.json").exists()
    res, _ = calibrate("hand-eye", "--tool", "tactile", "--cad", "1 2 3", "--out", tmp_path / "x.json")
    assert res.exit_code == 2 and "7" in res.stderr


def test_check_passes_the_true_lens_and_fails_a_wrong_one(folder, tmp_path):
    from nbs_edge.calibration import files

    d, board, truth = folder
    good = files.atomic_write_json(tmp_path / "good.json", files.intrinsics_dict("X", truth, 0.0, 0))
    res, chk = calibrate("check", "--from", d, "--board", board, "--intrinsics", good, "--threshold", "0.5",
                         "--json")
    assert res.exit_code == 0, res.output
    assert chk["passed"] and len(chk["views"]) == 14 and chk["worst_px"] < 0.5
    assert sorted(chk["skipped"]) == ["broken.png", "empty-table.jpg"]
    # 4 % off in focal length and without the lens terms: the same views fail
    wrong = dataclasses.replace(truth, fx=truth.fx * 1.04, fy=truth.fy * 1.04, dist=())
    bad = files.atomic_write_json(tmp_path / "bad.json", files.intrinsics_dict("X", wrong, 0.0, 0))
    res, chk = calibrate("check", "--from", d, "--board", board, "--intrinsics", bad, "--threshold", "0.5",
                         "--json")
    assert res.exit_code == 1 and not chk["passed"] and chk["worst_px"] > 0.5 and chk["failing"]
    res, _ = calibrate("check", "--from", d, "--board", board)
    assert res.exit_code == 2 and "--intrinsics" in res.stderr
