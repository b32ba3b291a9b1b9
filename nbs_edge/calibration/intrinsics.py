"""Camera intrinsics from ChArUco views: ``cv2.calibrateCamera`` (pinhole) or ``cv2.fisheye.calibrate``.

Pinhole distortion terms: ``k1k2p1p2`` (default; k3 fixed at 0), ``k3`` (k1 k2 p1 p2 k3) or
``rational`` (k1..k6 with ``CALIB_RATIONAL_MODEL``). Extra terms trade against the principal
point when views are few, so they are used only on request.

Outlier rejection: after each solve, views whose RMS reprojection error exceeds
``max(reject_floor_px, reject_factor * median)`` are dropped and the solve repeats (at most
``max_rounds`` times, never below ``min_views`` views). The dropped views are reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.calibration.cvmodel import fisheye_from_cv, pinhole_from_cv, pose_from_rt
from nbs_edge.calibration.detect import BoardView, Detections, SkippedView
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera

Model = Literal["pinhole", "fisheye"]
Terms = Literal["k1k2p1p2", "k3", "rational"]
N_DIST = {"k1k2p1p2": 4, "k3": 5, "rational": 8}
COVERAGE_GRID = (8, 6)


@dataclass
class IntrinsicsResult:
    """A solved camera and how well each view agrees with it."""

    camera: PinholeCamera | FisheyeCamera
    model: Model
    terms: str
    rms_px: float  # over every corner of the used views
    per_view_px: dict[str, float]  # RMS per used view
    rejected: dict[str, float]  # view -> RMS when it was dropped
    skipped: list[SkippedView]
    T_camera_board: dict[str, np.ndarray]  # used view -> [4, 4]
    corners_cv: dict[str, np.ndarray] = field(default_factory=dict)  # used view -> [N, 2]
    residuals_px: dict[str, np.ndarray] = field(default_factory=dict)  # used view -> [N, 2] projected - detected

    @property
    def views_used(self) -> int:
        return len(self.per_view_px)

    def coverage(self, grid: tuple[int, int] = COVERAGE_GRID) -> float:
        """Fraction of a grid of image cells holding at least one used corner."""
        w, h = self.camera.width, self.camera.height
        hit = np.zeros(grid[::-1], bool)
        for c in self.corners_cv.values():
            i = np.clip((c[:, 1] + 0.5) / h * grid[1], 0, grid[1] - 1).astype(int)
            j = np.clip((c[:, 0] + 0.5) / w * grid[0], 0, grid[0] - 1).astype(int)
            hit[i, j] = True
        return float(hit.mean())

    def summary(self) -> dict[str, float | int]:
        """The JSON figures: rms_px, views_used, fx, fy, cx, cy."""
        c = self.camera
        return {"rms_px": self.rms_px, "views_used": self.views_used, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy}


def _points(spec: BoardSpec, views: list[BoardView]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    corners = spec.corner_points()
    obj = [corners[v.ids].reshape(-1, 1, 3).astype(np.float64) for v in views]
    img = [v.corners_cv.reshape(-1, 1, 2).astype(np.float64) for v in views]
    return obj, img


def _solve_once(spec: BoardSpec, views: list[BoardView], model: Model, terms: str,
                size: tuple[int, int]) -> tuple[PinholeCamera | FisheyeCamera, list[np.ndarray], list[np.ndarray]]:
    """One OpenCV solve: (camera, per-view T_camera_board, per-view residuals [N, 2])."""
    import cv2

    obj, img = _points(spec, views)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
    try:
        if model == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, size, np.eye(3), np.zeros((4, 1)), flags=flags,
                                                          criteria=criteria)
            camera: PinholeCamera | FisheyeCamera = fisheye_from_cv(K, D, size)
            proj = [cv2.fisheye.projectPoints(o, r, t, K, D)[0] for o, r, t in zip(obj, rvecs, tvecs, strict=True)]
        else:
            flags = {"k1k2p1p2": cv2.CALIB_FIX_K3, "k3": 0, "rational": cv2.CALIB_RATIONAL_MODEL}[terms]
            n = N_DIST[terms]
            _, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, None, np.zeros(n), flags=flags,
                                                        criteria=criteria)
            camera = pinhole_from_cv(K, D, size, n)
            proj = [cv2.projectPoints(o, r, t, K, D)[0] for o, r, t in zip(obj, rvecs, tvecs, strict=True)]
    except cv2.error as exc:
        raise DataError(f"OpenCV {model} calibration failed on {len(views)} views: {exc.err}") from None
    poses = [pose_from_rt(r, t) for r, t in zip(rvecs, tvecs, strict=True)]
    residuals = [(p - i).reshape(-1, 2) for p, i in zip(proj, img, strict=True)]
    return camera, poses, residuals


def solve_intrinsics(detections: Detections, spec: BoardSpec, model: Model = "pinhole", terms: Terms = "k1k2p1p2",
                     min_views: int = 6, reject_factor: float = 3.0, reject_floor_px: float = 0.5,
                     max_rounds: int = 3) -> IntrinsicsResult:
    """Solve the camera from the detected views (see the module docstring); TooFewViewsError below ``min_views``."""
    if model not in ("pinhole", "fisheye"):
        raise DataError(f"--model must be pinhole or fisheye, got {model!r}")
    if terms not in N_DIST:
        raise DataError(f"--terms must be one of {', '.join(N_DIST)}, got {terms!r}")
    detections.require(min_views, f"{model} intrinsics")
    sizes = {v.image_size for v in detections.views}
    if len(sizes) != 1:
        raise DataError(f"intrinsics: views have different image sizes {sorted(sizes)}")
    size = sizes.pop()
    views = list(detections.views)
    rejected: dict[str, float] = {}
    for round_ in range(max_rounds + 1):
        camera, poses, residuals = _solve_once(spec, views, model, terms, size)
        errs = np.array([float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) for r in residuals])
        limit = max(reject_floor_px, reject_factor * float(np.median(errs)))
        drop = [int(i) for i in np.argsort(-errs) if errs[i] > limit][: max(0, len(views) - min_views)]
        if not drop or round_ == max_rounds:
            break
        rejected.update({views[i].name: float(errs[i]) for i in drop})
        views = [v for i, v in enumerate(views) if i not in set(drop)]
    all_res = np.concatenate(residuals)
    return IntrinsicsResult(
        camera=camera, model=model, terms="fisheye" if model == "fisheye" else terms,
        rms_px=float(np.sqrt(np.mean(np.sum(all_res * all_res, axis=1)))),
        per_view_px={v.name: float(e) for v, e in zip(views, errs, strict=True)}, rejected=rejected,
        skipped=list(detections.skipped), T_camera_board={v.name: T for v, T in zip(views, poses, strict=True)},
        corners_cv={v.name: v.corners_cv for v in views},
        residuals_px={v.name: r for v, r in zip(views, residuals, strict=True)})


__all__ = ["COVERAGE_GRID", "IntrinsicsResult", "Model", "N_DIST", "Terms", "solve_intrinsics"]
