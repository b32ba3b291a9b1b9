"""Camera models <-> OpenCV's (K, distortion), across the two pixel conventions, and pose helpers.

OpenCV's image coordinates put the centre of pixel (0, 0) at (0, 0); nbs-edge's put it at
(0.5, 0.5). The same lens therefore has ``cx_cv = cx - 0.5`` and ``cy_cv = cy - 0.5``; focal
lengths and distortion are the same.
"""

from __future__ import annotations

import numpy as np

from nbs_edge.geometry import FisheyeCamera, PinholeCamera, make_pose

HALF_PIXEL = 0.5


def cv_K(camera: PinholeCamera | FisheyeCamera) -> np.ndarray:
    """OpenCV camera matrix (3, 3) of an nbs-edge camera model."""
    return np.array([[camera.fx, 0.0, camera.cx - HALF_PIXEL], [0.0, camera.fy, camera.cy - HALF_PIXEL],
                     [0.0, 0.0, 1.0]])


def cv_dist(camera: PinholeCamera | FisheyeCamera) -> np.ndarray:
    """OpenCV distortion vector: pinhole (k1, k2, p1, p2[, k3, ...]) (zeros when none), fisheye (k1..k4)."""
    if isinstance(camera, FisheyeCamera):
        return np.asarray(camera.k, dtype=np.float64)
    return np.asarray(camera.dist, dtype=np.float64) if camera.dist else np.zeros(4)


def pinhole_from_cv(K: np.ndarray, dist: np.ndarray, size: tuple[int, int], n_dist: int) -> PinholeCamera:
    """PinholeCamera (nbs-edge pixel convention) from OpenCV K and the first ``n_dist`` coefficients."""
    d = np.asarray(dist, dtype=np.float64).ravel()
    return PinholeCamera(int(size[0]), int(size[1]), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + HALF_PIXEL,
                         float(K[1, 2]) + HALF_PIXEL, tuple(float(v) for v in d[:n_dist]))


def fisheye_from_cv(K: np.ndarray, D: np.ndarray, size: tuple[int, int]) -> FisheyeCamera:
    d = np.asarray(D, dtype=np.float64).ravel()
    return FisheyeCamera(int(size[0]), int(size[1]), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + HALF_PIXEL,
                         float(K[1, 2]) + HALF_PIXEL, (float(d[0]), float(d[1]), float(d[2]), float(d[3])))


def pose_from_rt(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """T (4, 4) from an OpenCV rotation vector and translation."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return make_pose(R, np.asarray(tvec, dtype=np.float64).reshape(3))


def rt_from_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(T, dtype=np.float64)[:3, :3])
    return rvec.reshape(3, 1), np.asarray(T, dtype=np.float64)[:3, 3].reshape(3, 1).copy()


def project_cv(camera: PinholeCamera | FisheyeCamera, points_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points [N, 3] to OpenCV pixel coordinates [N, 2] through the camera's lens model."""
    import cv2

    pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 1, 3)
    zero = np.zeros((3, 1))
    if isinstance(camera, FisheyeCamera):
        uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, cv_K(camera), cv_dist(camera))
    else:
        uv, _ = cv2.projectPoints(pts, zero, zero, cv_K(camera), cv_dist(camera))
    return uv.reshape(-1, 2)


__all__ = ["HALF_PIXEL", "cv_K", "cv_dist", "fisheye_from_cv", "pinhole_from_cv", "pose_from_rt", "project_cv",
           "rt_from_pose"]
