"""Calibration on real devices, opt-in (the arm moves: keep the cell clear):

    pytest tests/calibration --hil=kinova:HOST --hil=oakd:SERIAL          # or --hil=realsense:SERIAL
    pytest tests/calibration --hil=densetact:/dev/v4l/by-id/...

Needs ``$NBS_HIL_BOARD`` (the board.toml of a ChArUco board lying on the table, in view of the camera at
the arm's current pose) and the Kortex credentials in ``$NBS_KORTEX_USERNAME`` / ``$NBS_KORTEX_PASSWORD``.
DenseTact: ``$NBS_HIL_DENSETACT_CALIBRATION`` (the sensor's current calibration JSON; the gel must not touch
anything). The same commands run as on the twins; the figures asked are the ones a good real cell reaches.
"""

from __future__ import annotations

import os

import pytest
import tomli_w

from tests.calibration.cli_utils import calibrate


def _camera(hil_targets: dict[str, str]) -> dict[str, str]:
    for kind in ("oakd", "realsense"):
        if kind in hil_targets:
            return {"type": kind, "serial": hil_targets[kind]}
    pytest.skip("needs a real camera too: --hil=oakd:SERIAL or --hil=realsense:SERIAL")


def _board() -> str:
    board = os.environ.get("NBS_HIL_BOARD")
    if not board:
        pytest.skip("set $NBS_HIL_BOARD to the board.toml of the board on the table")
    return board


@pytest.mark.hil("kinova")
def test_real_rig_intrinsics_hand_eye_and_check(hil_target, hil_targets, tmp_path):
    board = _board()
    cfg = tmp_path / "rig.toml"
    cfg.write_text(tomli_w.dumps({"camera": {**_camera(hil_targets), "width": 640, "height": 480, "fps": 15.0},
                                  "arm": {"type": "kortex", "host": hil_target}}))
    intr = tmp_path / "intrinsics.json"
    res, js = calibrate("intrinsics", "-c", cfg, "--board", board, "--views", "16", "--out", intr, "--json")
    assert res.exit_code == 0, res.output
    assert js["rms_px"] < 1.0 and js["views_used"] >= 10
    he = tmp_path / "hand_eye.json"
    res, js = calibrate("hand-eye", "-c", cfg, "--board", board, "--intrinsics", intr, "--poses", "14",
                        "--out", he, "--record", tmp_path / "hand_eye.mcap", "--json")
    assert res.exit_code == 0, res.output
    assert js["consistency_mm"] < 2.0 and js["consistency_deg"] < 0.5
    res, chk = calibrate("check", "-c", cfg, "--board", board, "--intrinsics", intr, "--views", "4", "--json")
    assert res.exit_code == 0 and chk["passed"], res.output


@pytest.mark.hil("densetact")
def test_real_densetact_gel_circle(hil_target, tmp_path):
    current = os.environ.get("NBS_HIL_DENSETACT_CALIBRATION")
    if not current:
        pytest.skip("set $NBS_HIL_DENSETACT_CALIBRATION to the sensor's current calibration JSON")
    cfg = tmp_path / "dt.toml"
    cfg.write_text(tomli_w.dumps({"tactile": {"type": "densetact", "device_path": hil_target,
                                              "calibration_file": current}}))
    res, js = calibrate("tactile", "-c", cfg, "--frames", "30", "--out", tmp_path / "dt.json", "--json")
    # a gel circle larger than the old mask cannot be seen through the driver's crop: then it says so
    assert res.exit_code == 0 or "calibrate from raw frames" in res.stderr, res.output
    if res.exit_code == 0:
        assert 100 < js["radius_px"] < 400
