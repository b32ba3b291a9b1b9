"""Board spec, OpenCV's board, and the printable files: what any ChArUco tool reads must match the spec."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from nbs_edge.calibration.board import BoardSpec, write_board_files
from nbs_edge.errors import ConfigError


def test_toml_round_trip_has_exactly_the_issue_keys(tmp_path):
    spec = BoardSpec(9, 6, 0.025, 0.018, "DICT_4X4_50")
    p = tmp_path / "b.toml"
    p.write_text(spec.to_toml())
    back = BoardSpec.load(p)
    assert back.to_dict() == spec.to_dict() == {"squares_x": 9, "squares_y": 6, "square_m": 0.025,
                                                "marker_m": 0.018, "dictionary": "DICT_4X4_50"}
    assert back.source == str(p)


@pytest.mark.parametrize(("text", "needle"), [
    ('squares_x = 7\nsquares_y = 5\nsquare_m = 0.04\nmarker_m = 0.03\ndictionary = "DICT_9X9_1"', "DICT_9X9_1"),
    ('squares_x = 7\nsquares_y = 5\nsquare_m = 0.04\nmarker_m = 0.05\ndictionary = "DICT_5X5_100"', "marker_m"),
    ('squares_x = 1\nsquares_y = 5\nsquare_m = 0.04\nmarker_m = 0.03\ndictionary = "DICT_5X5_100"', "squares_x"),
    ('squares_x = 7\nsquares_y = 5\nsquare_m = 0.04\ndictionary = "DICT_5X5_100"', "missing key(s) marker_m"),
    ('squares_x = 7\nsquares_y = 5\nsquare_m = 0.04\nmarker_m = 0.03\ndictionary = "DICT_5X5_100"\nsize = 3',
     "unknown key(s) size"),
    ('squares_x = 20\nsquares_y = 20\nsquare_m = 0.04\nmarker_m = 0.03\ndictionary = "DICT_4X4_50"', "needs 200"),
    ("squares_x = [", "not valid TOML"),
])
def test_bad_specs_name_the_file_and_the_key(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        BoardSpec.load(p)
    assert str(p) in str(err.value) and needle in str(err.value)


def test_png_is_opencvs_board_and_a_fresh_charuco_tool_finds_every_corner_in_place(tmp_path):
    spec = BoardSpec(6, 4, 0.03, 0.022, "DICT_5X5_100")
    paths = write_board_files(spec, tmp_path / "out", dpi=150, margin_mm=10.0)
    img = cv2.imread(str(paths["png"]), cv2.IMREAD_GRAYSCALE)
    px = round(0.03 * 1000 / 25.4 * 150)  # pixels per square at 150 dpi
    margin = round(10.0 / 25.4 * 150)
    assert img.shape == (4 * px + 2 * margin, 6 * px + 2 * margin)
    # an independent reader: a CharucoBoard built from the TOML's values alone
    t = BoardSpec.load(paths["toml"])
    board = cv2.aruco.CharucoBoard((t.squares_x, t.squares_y), t.square_m, t.marker_m,
                                   cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert ids is not None and len(ids) == spec.n_corners
    expected = board.getChessboardCorners()[ids.ravel(), :2] / 0.03 * px + margin - 0.5  # OpenCV pixel centres
    assert np.abs(corners.reshape(-1, 2) - expected).max() < 0.2


def test_pdf_page_is_the_board_at_true_scale_plus_margins(tmp_path):
    spec = BoardSpec(7, 5, 0.04, 0.03)
    paths = write_board_files(spec, tmp_path, dpi=72, margin_mm=10.0)
    pdf = paths["pdf"].read_bytes()
    assert pdf.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", pdf).group(1).split()]
    w_pt, h_pt = box[2] - box[0], box[3] - box[1]
    assert w_pt == pytest.approx((280 + 20) / 25.4 * 72, abs=0.5)  # points are 1/72 inch
    assert h_pt == pytest.approx((200 + 20) / 25.4 * 72, abs=0.5)


def test_bad_board_options_write_nothing(tmp_path):
    with pytest.raises(ConfigError):
        write_board_files(BoardSpec(7, 5, 0.04, 0.03), tmp_path / "x", dpi=10)
    assert not (tmp_path / "x").exists()
