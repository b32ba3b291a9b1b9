"""A board spec that does not match the markers seen is refused, naming the spec, before anything is solved."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.detect import BoardMismatchError, detect_views
from tests.calibration.conftest import rendered


@pytest.fixture(scope="module")
def named():
    return rendered("intrinsics", 14).named()[:4]  # the twin's board: 7x5, DICT_5X5_100, 40/30 mm


def test_the_right_spec_passes(named):
    det = detect_views(named, BoardSpec(source="right.toml"))
    assert len(det.views) == 4 and not det.skipped


@pytest.mark.parametrize(("spec", "needle"), [
    (BoardSpec(7, 5, 0.04, 0.03, "DICT_4X4_50", "wrong-dict.toml"), "DICT_5X5_50 finds"),
    (BoardSpec(5, 4, 0.04, 0.03, "DICT_5X5_100", "small.toml"), "does not have"),
    (BoardSpec(8, 6, 0.04, 0.03, "DICT_5X5_100", "layout.toml"), "layout"),
    (BoardSpec(7, 5, 0.04, 0.02, "DICT_5X5_100", "marker.toml"), "the spec says 20 mm"),
])
def test_mismatching_specs_are_refused_naming_the_spec(named, spec, needle):
    with pytest.raises(BoardMismatchError) as err:
        detect_views(named, spec)
    msg = str(err.value)
    assert spec.source in msg and needle in msg


def test_a_scene_without_any_markers_is_no_mismatch(named):
    blank = [("a", np.full_like(named[0][1], 128)), ("b", np.zeros_like(named[0][1]))]
    det = detect_views(blank, BoardSpec())
    assert not det.views and [s.name for s in det.skipped] == ["a", "b"]


def test_other_markers_beside_a_found_board_are_not_a_mismatch(named):
    import cv2

    name, img = named[0]
    stray = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100), 60, 40)
    patched = img.copy()
    patched[170:230, 5:65] = 255  # a white card with marker 60 (the 7x5 board has ids 0..16)
    patched[180:220, 15:55] = stray[..., None]
    det = detect_views([(name, patched)], BoardSpec())
    assert len(det.views) == 1 and 60 in det.views[0].marker_ids.tolist()
    alone = np.full_like(img, 128)
    alone[100:160, 140:200] = patched[170:230, 5:65]  # without the board the card does count against the spec
    with pytest.raises(BoardMismatchError, match=r"ids \[60\]"):
        detect_views([(name, alone)], BoardSpec())
