"""Pose noise: the arm's reported camera pose differs from the true one by a small error.

T_reported = T_true @ [exp(omega), tau], with omega ~ N(0, (``pose_noise_rot_deg`` in rad)^2 I3)
(a rotation vector) and tau ~ N(0, ``pose_noise_trans_m``^2 I3), both in the camera frame: the
per-view error that camera optimisation corrects. Draws are seeded per frame, so a frame's
reported pose is reproducible.
"""

from __future__ import annotations

import numpy as np

from nbs_edge.config import SimSensorConfig
from nbs_edge.geometry import axis_angle_to_matrix, make_pose


class PoseNoise:
    def __init__(self, cfg: SimSensorConfig | None = None) -> None:
        self.cfg = cfg or SimSensorConfig()

    def error(self, rng: np.random.Generator) -> np.ndarray:
        """The error transform E (4, 4): T_reported = T_true @ E."""
        rot = np.deg2rad(self.cfg.pose_noise_rot_deg) * rng.standard_normal(3)
        trans = self.cfg.pose_noise_trans_m * rng.standard_normal(3)
        return make_pose(axis_angle_to_matrix(rot), trans)

    def perturb(self, T_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Reported pose (4, 4) for the true pose T_true (4, 4)."""
        return np.asarray(T_true, dtype=np.float64) @ self.error(rng)
