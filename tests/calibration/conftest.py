"""Shared fixtures of the calibration tests: the calib twin's config, planned poses and rendered views.

Views are rendered straight through :class:`SimWorld` (exact render at the arm's FK pose, then the
RGB-D sensor model), cached per parameter set so that a module renders each set once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.geometry import axis_angle_to_matrix, make_pose

LENS = (-0.12, 0.05, 0.001, -0.0008)  # k1 k2 p1 p2 of the twin's lens in these tests
HAND_EYE_OFFSET_DEG = (1.2, -0.8, 1.5)  # true camera pose = nominal turned by these (camera frame) ...
HAND_EYE_OFFSET_M = (0.004, -0.003, 0.006)  # ... and moved by these


def true_hand_eye(cfg: NbsConfig) -> np.ndarray:
    """The nominal hand_eye.T_tcp_camera moved by the offset above: the twin's true T_tcp_camera [4, 4]."""
    nominal = np.asarray(cfg.hand_eye.T_tcp_camera, dtype=np.float64)
    return nominal @ make_pose(axis_angle_to_matrix(np.radians(HAND_EYE_OFFSET_DEG)), HAND_EYE_OFFSET_M)


def calib_config(width: int = 320, height: int = 240, lens: tuple[float, ...] = LENS, **sim: Any) -> NbsConfig:
    """The calib scene at width x height with the test lens and the true hand-eye offset (pose noise on)."""
    cfg = NbsConfig()
    cfg.scene.name = "calib"
    cfg.camera.width, cfg.camera.height = width, height
    cfg.sim.camera_distortion = list(lens)
    cfg.sim.T_tcp_camera_true = true_hand_eye(cfg).tolist()
    cfg.sim.realtime_moves = False
    for k, v in sim.items():
        setattr(cfg.sim, k, v)
    return cfg


@cache
def kinematics() -> Any:
    from nbs_edge.planning.kinematics import Gen3Kinematics

    return Gen3Kinematics()


@dataclass(frozen=True, eq=False)
class RenderedSet:
    world: Any  # SimWorld
    names: list[str]
    images: list[np.ndarray]  # sensor colour (RGB uint8)
    T_base_tcp: list[np.ndarray]  # the arm's pose at each view (exact FK)

    def named(self) -> list[tuple[str, np.ndarray]]:
        return list(zip(self.names, self.images, strict=True))


@cache
def rendered(purpose: str, n: int, width: int = 320, height: int = 240, seed: int = 0) -> RenderedSet:
    """``n`` views of the calib twin from a planned pose set (``purpose``: "intrinsics" or "hand_eye")."""
    from nbs_edge.calibration.poses import PoseSetOptions, plan_board_poses
    from nbs_edge.sims.world import SimWorld
    from tests.torch_threads import one_thread

    cfg = calib_config(width, height)
    world = SimWorld(cfg)
    board = world.scene.board
    opts = getattr(PoseSetOptions, purpose)(n, seed)
    kin = kinematics()
    with one_thread():
        poses = plan_board_poses(board.T_base_board, board.spec.corner_points(), world.camera,
                                 np.asarray(cfg.hand_eye.T_tcp_camera), kin, cfg.planning, cfg.arm.workspace, opts)
        tcp = [kin.fk(p.q)[0] for p in poses]
    images = []
    for i, T in enumerate(tcp):
        world.set_tcp_pose(T)
        images.append(world.camera_view(i).frame.color)
    return RenderedSet(world, [p.name for p in poses], images, tcp)
