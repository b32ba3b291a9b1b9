"""Pose sets around the board: reachable (our FK of the IK solution), inside the workspace, board in view,
rotations spread about all three axes."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.calibration.handeye import check_pose_set, distinct_axes, relative_rotation_axes
from nbs_edge.calibration.poses import PoseSetOptions, board_visible_fraction, plan_board_poses
from nbs_edge.config import WorkspaceBox
from nbs_edge.errors import DataError
from nbs_edge.planning.kinematics import rotation_error
from tests.calibration.conftest import calib_config, kinematics
from tests.torch_threads import one_thread


@pytest.fixture(scope="module")
def setup():
    from nbs_edge.sims.world import SimWorld

    cfg = calib_config(64, 48)
    world = SimWorld(cfg)
    return cfg, world.scene.board, world.camera


def _plan(setup, opts, workspace=None):
    cfg, board, camera = setup
    with one_thread():
        return plan_board_poses(board.T_base_board, board.spec.corner_points(), camera,
                                np.asarray(cfg.hand_eye.T_tcp_camera), kinematics(), cfg.planning,
                                workspace or cfg.arm.workspace, opts)


def test_hand_eye_set_is_reachable_in_view_and_spread(setup):
    cfg, board, camera = setup
    poses = _plan(setup, PoseSetOptions.hand_eye(14))
    assert len(poses) == 14 and len({p.name for p in poses}) == 14
    q = np.stack([p.q for p in poses])
    T = np.stack([p.T_base_tcp for p in poses])
    fk = kinematics().fk(q)
    assert np.all(np.linalg.norm(fk[:, :3, 3] - T[:, :3, 3], axis=1) <= cfg.planning.pos_tolerance_m)
    assert np.all(rotation_error(fk[:, :3, :3], T[:, :3, :3]) <= cfg.planning.rot_tolerance_rad)
    assert np.all(kinematics().within_limits(q))
    lo, hi = np.asarray(cfg.arm.workspace.min_xyz), np.asarray(cfg.arm.workspace.max_xyz)
    assert np.all((T[:, :3, 3] >= lo) & (T[:, :3, 3] <= hi))
    assert all(board_visible_fraction(p.T_base_camera, board.T_base_board, board.spec.corner_points(), camera) == 1.0
               for p in poses)
    check_pose_set(T)  # not degenerate
    assert len(distinct_axes(relative_rotation_axes(T))) >= 10


def test_a_workspace_that_excludes_the_board_says_why(setup):
    with pytest.raises(DataError, match="outside workspace"):
        _plan(setup, PoseSetOptions.hand_eye(6), WorkspaceBox(min_xyz=(-0.9, -0.9, 0.0), max_xyz=(0.2, 0.9, 1.2)))
