"""Poses inside the table or an object, or looking at nothing, give valid frames; bad poses clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import look_at
from nbs_edge.sims.world import SimWorld
from tests.sims.conftest import fast_cfg


@pytest.fixture(scope="module")
def world() -> SimWorld:
    return SimWorld(fast_cfg())


def _check_valid(view) -> None:
    f = view.frame
    assert np.all(np.isfinite(f.depth)) and np.all(f.depth >= 0)
    assert f.color.dtype == np.uint8 and np.all(np.isfinite(f.T_base_camera))
    assert np.all(np.isfinite(view.truth.depth)) and np.all(np.isfinite(view.truth.normals))
    assert np.all(np.isfinite(view.truth.mirror_depth))


@pytest.mark.parametrize("eye,target", [
    ((0.5, 0.0, -0.02), (0.6, 0.0, -0.02)),   # inside the table slab
    ((0.5, 0.0, 0.05), (0.5, 0.1, 0.05)),     # inside the bunny
    ((0.5, 0.0, 0.3), (0.6, 0.0, 2.5)),       # looking up at the ceiling, away from the object
    ((5.0, 0.0, 0.5), (9.0, 0.0, 0.5)),       # outside the room, looking away from everything
])
def test_odd_poses_give_valid_frames(world, eye, target):
    view = world.camera_view(0, look_at(eye, target))
    _check_valid(view)
    assert not view.truth.object_mask.any() or eye[2] == 0.05


def test_looking_at_nothing_is_an_empty_frame(world):
    view = world.camera_view(1, look_at((5.0, 0.0, 0.5), (9.0, 0.0, 0.5)))
    assert not view.truth.hit.any() and np.all(view.frame.depth == 0)
    assert np.all(view.truth.instances == 0)


def test_inside_an_object_has_no_depth_readings_closer_than_the_minimum(world):
    view = world.camera_view(2, look_at((0.5, 0.0, 0.05), (0.5, 0.1, 0.05)))
    near = (view.truth.depth > 0) & (view.truth.depth < world.cfg.sim.sensor.depth_min_m)
    assert np.all(view.frame.depth[near] == 0)


def test_invalid_poses_are_data_errors(world):
    with pytest.raises(DataError, match="T_base_camera"):
        world.camera_view(0, np.full((4, 4), np.nan))
    with pytest.raises(DataError, match="T_base_camera"):
        world.camera_view(0, np.eye(3))
