"""PriorView and mask checks reject bad input with typed errors that say where."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.priors.views import PriorView, check_masks

CAM = PinholeCamera.from_fov(8, 6, 60)


def test_good_view_converts_depth_to_float32():
    v = PriorView(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float64), CAM, view_id="a")
    assert v.depth.dtype == np.float32 and v.shape == (6, 8) and v.has_sensor_depth


@pytest.mark.parametrize(("rgb", "depth", "needle"), [
    (np.zeros((6, 8, 3), np.float32), np.zeros((6, 8)), "rgb must be uint8"),
    (np.zeros((6, 9, 3), np.uint8), np.zeros((6, 8)), "rgb must be uint8 \\[6, 8, 3\\]"),
    (np.zeros((6, 8, 3), np.uint8), np.zeros((5, 8)), "depth must be \\[6, 8\\]"),
    (np.zeros((6, 8, 3), np.uint8), np.full((6, 8), np.nan), "NaN"),
    (np.zeros((6, 8, 3), np.uint8), -np.ones((6, 8)), "negative"),
])
def test_bad_views_name_the_view_and_the_field(rgb, depth, needle):
    with pytest.raises(DataError, match=needle) as exc:
        PriorView(rgb, depth, CAM, view_id="cam7")
    assert "view cam7" in str(exc.value)


def test_bad_pose_and_masks():
    with pytest.raises(DataError, match="T_world_camera"):
        PriorView(np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8)), CAM, np.eye(3))
    assert check_masks(np.ones((2, 6, 8), np.uint8), (6, 8)).dtype == bool
    with pytest.raises(DataError, match=r"expected \[M, 6, 8\]"):
        check_masks(np.ones((2, 8, 6), bool), (6, 8))
