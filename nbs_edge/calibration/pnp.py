"""Board pose in one view (``cv2.solvePnP``) and its reprojection error; ``calibrate check`` over views."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.cvmodel import cv_dist, cv_K, pose_from_rt, project_cv
from nbs_edge.calibration.detect import BoardView, SkippedView
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera, transform_points


@dataclass(frozen=True, eq=False)
class BoardPose:
    """T_camera_board [4, 4] of one view and the RMS / max reprojection error of its corners (px)."""

    name: str
    T_camera_board: np.ndarray
    rms_px: float
    max_px: float
    n: int


def board_pose(view: BoardView, spec: BoardSpec, camera: PinholeCamera | FisheyeCamera) -> BoardPose:
    """Board pose by planar PnP (IPPE, refined by Levenberg-Marquardt) with the given camera model."""
    import cv2

    if view.image_size != (camera.width, camera.height):
        raise DataError(f"view {view.name}: image is {view.image_size[0]}x{view.image_size[1]}, the camera model "
                        f"is {camera.width}x{camera.height}")
    obj = spec.corner_points()[view.ids].astype(np.float64)
    img = view.corners_cv.astype(np.float64)
    if isinstance(camera, FisheyeCamera):  # PnP on undistorted normalised points
        norm = cv2.fisheye.undistortPoints(img.reshape(-1, 1, 2), cv_K(camera), cv_dist(camera)).reshape(-1, 2)
        K, dist = np.eye(3), np.zeros(4)
        pts = norm
    else:
        K, dist, pts = cv_K(camera), cv_dist(camera), img
    ok, rvec, tvec = cv2.solvePnP(obj, pts, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise DataError(f"view {view.name}: solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, pts, K, dist, rvec, tvec)
    T = pose_from_rt(rvec, tvec)
    res = reprojection_residuals(obj, img, T, camera)
    e = np.linalg.norm(res, axis=1)
    return BoardPose(view.name, T, float(np.sqrt(np.mean(e * e))), float(e.max()), len(e))


def reprojection_residuals(obj: np.ndarray, img_cv: np.ndarray, T_camera_board: np.ndarray,
                           camera: PinholeCamera | FisheyeCamera) -> np.ndarray:
    """Projected minus detected corners [N, 2] (px) for board points obj [N, 3] at T_camera_board."""
    return project_cv(camera, transform_points(T_camera_board, obj)) - img_cv


@dataclass
class CheckResult:
    """``calibrate check``: per-view RMS reprojection error with the current calibration, against a threshold."""

    per_view_px: dict[str, float]
    skipped: list[SkippedView]
    threshold_px: float
    poses: dict[str, np.ndarray]

    @property
    def worst_px(self) -> float:
        return max(self.per_view_px.values()) if self.per_view_px else float("nan")

    @property
    def failing(self) -> list[str]:
        return [n for n, e in self.per_view_px.items() if e > self.threshold_px]

    @property
    def passed(self) -> bool:
        return bool(self.per_view_px) and not self.failing

    def summary(self) -> dict[str, object]:
        return {"views": self.per_view_px, "worst_px": self.worst_px, "threshold_px": self.threshold_px,
                "failing": self.failing, "skipped": {s.name: s.reason for s in self.skipped}, "passed": self.passed}


def check_views(views: list[BoardView], skipped: list[SkippedView], spec: BoardSpec,
                camera: PinholeCamera | FisheyeCamera, threshold_px: float) -> CheckResult:
    """Per-view reprojection error of the board at its PnP pose with ``camera`` (the current calibration)."""
    if threshold_px <= 0:
        raise DataError(f"--threshold must be positive, got {threshold_px}")
    poses = [board_pose(v, spec, camera) for v in views]
    return CheckResult({p.name: p.rms_px for p in poses}, list(skipped), threshold_px,
                       {p.name: p.T_camera_board for p in poses})


__all__ = ["BoardPose", "CheckResult", "board_pose", "check_views", "reprojection_residuals"]
