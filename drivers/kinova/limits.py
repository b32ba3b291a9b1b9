"""Client-side motion limits: workspace box, joint limits, speed and acceleration caps.

Every check runs before a motion request is encoded, so a refused move puts nothing on the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from nbs_edge.errors import DeviceOperationError

if TYPE_CHECKING:
    from nbs_edge.config import ArmConfig
    from nbs_edge.planning.kinematics import Gen3Kinematics

CONTINUOUS = np.array([True, False, True, False, True, False, True])  # Gen3 joints 1/3/5/7 turn without limit


class MotionRefusedError(DeviceOperationError):
    """A move was refused by the client's limits before anything was sent."""


@dataclass
class MotionLimits:
    workspace_min: np.ndarray  # [3] m, base frame
    workspace_max: np.ndarray  # [3] m
    max_joint_speed: float  # rad/s
    max_cartesian_speed: float  # m/s
    max_cartesian_accel: float  # m/s^2
    joint_limits: np.ndarray | None = None  # [7, 2] rad (None: no joint-limit check)
    kinematics: Gen3Kinematics | None = None  # FK for joint-move workspace checks (None: skipped)
    path_samples: int = 16

    @classmethod
    def from_arm_config(cls, arm: ArmConfig, kinematics: Gen3Kinematics | None = None) -> MotionLimits:
        return cls(np.asarray(arm.workspace.min_xyz, float), np.asarray(arm.workspace.max_xyz, float),
                   arm.max_joint_speed_rad_s, arm.max_cartesian_speed_m_s, arm.max_cartesian_accel_m_s2,
                   None if kinematics is None else kinematics.joint_limits, kinematics)

    def _check_box(self, p: np.ndarray, what: str) -> None:
        if np.any(p < self.workspace_min - 1e-9) or np.any(p > self.workspace_max + 1e-9):
            raise MotionRefusedError(
                f"kortex: {what} at {np.round(p, 4).tolist()} m is outside the workspace box "
                f"{self.workspace_min.tolist()}..{self.workspace_max.tolist()}; nothing sent")

    def check_pose_move(self, T: np.ndarray, speed: float, accel: float | None) -> None:
        """Refuse a Cartesian move whose target leaves the box (the straight path then stays inside:
        the box is convex) or whose speed / acceleration exceeds the configured caps."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise MotionRefusedError(f"kortex: target pose must be a finite 4x4, got shape {T.shape}; nothing sent")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise MotionRefusedError("kortex: target pose is not a rigid transform; nothing sent")
        if not (math.isfinite(speed) and 0 < speed <= self.max_cartesian_speed + 1e-12):
            raise MotionRefusedError(
                f"kortex: Cartesian speed {speed} m/s outside (0, {self.max_cartesian_speed}] m/s; nothing sent")
        if accel is not None and not (math.isfinite(accel) and 0 < accel <= self.max_cartesian_accel + 1e-12):
            raise MotionRefusedError(
                f"kortex: Cartesian acceleration {accel} m/s^2 outside (0, {self.max_cartesian_accel}]; nothing sent")
        self._check_box(T[:3, 3], "target")

    def check_joint_move(self, q_goal: np.ndarray, q_now: np.ndarray | None, speed: float) -> None:
        """Refuse a joint move above the speed cap, beyond joint limits, or whose sampled TCP path
        (linear joint interpolation, continuous joints the short way) leaves the box."""
        q_goal = np.asarray(q_goal, dtype=np.float64)
        if q_goal.shape != (7,) or not np.all(np.isfinite(q_goal)):
            raise MotionRefusedError(f"kortex: joint target must be 7 finite angles, got shape {q_goal.shape}; nothing sent")
        if not (math.isfinite(speed) and 0 < speed <= self.max_joint_speed + 1e-12):
            raise MotionRefusedError(
                f"kortex: joint speed {speed} rad/s outside (0, {self.max_joint_speed}] rad/s; nothing sent")
        wrapped = q_goal - 2 * math.pi * np.ceil((q_goal - math.pi) / (2 * math.pi))
        if self.joint_limits is not None:
            lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
            bad = [i + 1 for i in range(7) if not CONTINUOUS[i] and not lo[i] - 1e-9 <= wrapped[i] <= hi[i] + 1e-9]
            if bad:
                raise MotionRefusedError(f"kortex: joint(s) {bad} of the target outside their limits; nothing sent")
        if self.kinematics is None:
            return
        if q_now is None:
            path = wrapped[None]
        else:
            delta = np.where(CONTINUOUS, np.remainder(wrapped - q_now + math.pi, 2 * math.pi) - math.pi,
                             wrapped - q_now)
            s = np.linspace(0.0, 1.0, self.path_samples)[:, None]
            path = q_now[None] + s * delta[None]
        tcp = self.kinematics.fk(path)[:, :3, 3]
        self._check_box(tcp[-1], "target")
        for k, p in enumerate(tcp[:-1]):
            self._check_box(p, f"path sample {k}/{len(tcp) - 1}")
