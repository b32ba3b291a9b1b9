"""After every move: is the camera where the arm and the hand-eye transform say it is?

Two checks, each within ``supervisor.pose_check`` (default 2 cm / 2 deg: well above a twin's pose
noise, far below a camera that did not move with the arm):

1. the arm's measured TCP pose equals the commanded target (the arm went where it was sent);
2. the camera's reported pose, when the camera reports one (twins, tracked cameras), equals the
   measured TCP pose times ``hand_eye.T_tcp_camera``.

The view's pose is the camera's reported pose, or the measured TCP pose times the hand-eye
transform for cameras that know nothing of their pose (every real camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.config import PoseCheckConfig
from nbs_edge.errors import PoseMismatchError
from nbs_edge.geometry import inverse, rotation_angle


@dataclass(frozen=True)
class PoseDifference:
    """How far apart two poses are: translation (m) and rotation (deg)."""

    translation_m: float
    rotation_deg: float

    @classmethod
    def between(cls, T_a: np.ndarray, T_b: np.ndarray) -> PoseDifference:
        D = inverse(T_a) @ T_b
        return cls(float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3]))))

    def within(self, cfg: PoseCheckConfig) -> bool:
        return self.translation_m <= cfg.tolerance_m and self.rotation_deg <= cfg.tolerance_deg


def _fmt(T: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in T[:3, 3]) + "]"


def checked_camera_pose(T_base_camera_reported: np.ndarray | None, T_base_tcp_measured: np.ndarray,
                        T_tcp_camera: np.ndarray, T_base_tcp_target: np.ndarray | None,
                        cfg: PoseCheckConfig, where: str) -> tuple[np.ndarray, dict[str, float]]:
    """The view's camera pose [4, 4] and the check's figures; PoseMismatchError naming both poses.

    ``T_base_tcp_target`` is the commanded TCP pose (None: no target, e.g. the arm was not moved).
    """
    expected = T_base_tcp_measured @ T_tcp_camera
    figures: dict[str, float] = {}
    if T_base_tcp_target is not None:
        arm = PoseDifference.between(T_base_tcp_target, T_base_tcp_measured)
        figures.update(arm_error_m=arm.translation_m, arm_error_deg=arm.rotation_deg)
        if cfg.enabled and not arm.within(cfg):
            raise PoseMismatchError(
                f"{where}: the arm's measured TCP pose {_fmt(T_base_tcp_measured)} is {arm.translation_m * 100:.1f} cm "
                f"/ {arm.rotation_deg:.1f} deg from its target {_fmt(T_base_tcp_target)} (tolerance "
                f"{cfg.tolerance_m * 100:.1f} cm / {cfg.tolerance_deg:.1f} deg)")
    if T_base_camera_reported is None:
        return expected, figures
    cam = PoseDifference.between(expected, T_base_camera_reported)
    figures.update(camera_error_m=cam.translation_m, camera_error_deg=cam.rotation_deg)
    if cfg.enabled and not cam.within(cfg):
        raise PoseMismatchError(
            f"{where}: the camera reports its pose at {_fmt(T_base_camera_reported)}, but the arm's measured TCP "
            f"pose times hand_eye.T_tcp_camera puts it at {_fmt(expected)}: {cam.translation_m * 100:.1f} cm / "
            f"{cam.rotation_deg:.1f} deg apart (tolerance {cfg.tolerance_m * 100:.1f} cm / {cfg.tolerance_deg:.1f} deg)"
            "; check the hand-eye calibration and that the camera is the one on this arm")
    return np.asarray(T_base_camera_reported, dtype=np.float64), figures
