"""`nbs-edge calibrate intrinsics|check --mock` end to end at 640x480 against the twin's true lens (the slow
test of this folder), then `check` with the file written (a wrong file failing `check`: test_cli.py)."""

from __future__ import annotations

import json

import pytest

from tests.calibration.cli_utils import calibrate, example_config


@pytest.mark.slow
def test_intrinsics_mock_reaches_the_figures_then_check_passes(tmp_path):
    cfg = example_config(tmp_path, sim={"realtime_moves": False})  # moves at once: the figures do not need time
    out = tmp_path / "cal" / "intrinsics.json"
    res, js = calibrate("intrinsics", "--mock", "-c", cfg, "--views", "12", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    truth = js["truth"]
    assert (truth["width"], truth["height"]) == (640, 480)
    assert js["views_used"] <= 20
    assert abs(js["fx"] / truth["fx"] - 1) < 0.005 and abs(js["fy"] / truth["fy"] - 1) < 0.005
    assert abs(js["cx"] - truth["cx"]) < 3 and abs(js["cy"] - truth["cy"]) < 3
    assert js["rms_px"] < 0.5
    assert js["written"] and out.is_file() and out.with_suffix(".png").is_file()
    data = json.loads(out.read_text())
    assert data["serial"] == "sim-camera0" and data["fx"] == pytest.approx(js["fx"])
    # check: the twin camera now reports the written file (camera.intrinsics_file) and the board reprojects
    ok_cfg = example_config(tmp_path, camera={"intrinsics_file": str(out)}, sim={"realtime_moves": False})
    res, chk = calibrate("check", "--mock", "-c", ok_cfg, "--views", "3", "--threshold", "0.5", "--json")
    assert res.exit_code == 0, res.output
    assert chk["passed"] and len(chk["views"]) == 3 and chk["worst_px"] < 0.5
