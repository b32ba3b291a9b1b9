"""Rigid transforms and camera models.

Conventions (ARCHITECTURE.md): metres and radians; poses are ``T_a_b`` 4x4 float64 mapping
points in frame b to frame a; camera frames are OpenCV optical (x right, y down, z forward);
quaternions are (x, y, z, w). Pixel centres sit at +0.5 (pixel (0, 0) covers [0, 1)^2), as in
OpenCV and gsplat: a point projecting to u = cx lies on the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from nbs_edge.errors import DataError

ArrayLike = np.ndarray


# --------------------------------------------------------------------------- SE(3)


def make_pose(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Build T (4, 4) from a rotation R (3, 3) and translation t (3,)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def compose(*poses: ArrayLike) -> np.ndarray:
    """T_a_b @ T_b_c @ ... for any number of (..., 4, 4) poses."""
    out = np.asarray(poses[0], dtype=np.float64)
    for T in poses[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def inverse(T: ArrayLike) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4) without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: ArrayLike, points: ArrayLike) -> np.ndarray:
    """Apply T (4, 4) to points (..., 3)."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def quat_to_matrix(q_xyzw: ArrayLike) -> np.ndarray:
    """Unit quaternion(s) (..., 4) as (x, y, z, w) to rotation matrices (..., 3, 3). Normalises input."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12) or not np.all(np.isfinite(q)):
        raise DataError("quat_to_matrix: quaternion is zero or not finite")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: ArrayLike) -> np.ndarray:
    """Rotation matrix (3, 3) to a unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def axis_angle_to_matrix(rotvec: ArrayLike) -> np.ndarray:
    """Rodrigues: rotation vector (3,) (axis * angle, rad) to R (3, 3)."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    K /= theta
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def matrix_to_axis_angle(R: ArrayLike) -> np.ndarray:
    """Rotation R (3, 3) to a rotation vector (3,) with angle in [0, pi]."""
    q = matrix_to_quat(R)
    s = np.linalg.norm(q[:3])
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, q[3])
    return q[:3] / s * angle


def skew(v: ArrayLike) -> np.ndarray:
    """Cross-product matrix [v]_x (3, 3)."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle(R: ArrayLike) -> float:
    """Angle (rad) of a rotation matrix."""
    c = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera for an OpenCV camera at ``eye`` looking at ``target``.

    The optical axis (z) points at the target and the image x axis is horizontal (orthogonal to
    ``up``), so image "down" (y) has a component along -up. Raises DataError when eye == target
    or the view direction is parallel to ``up`` (x would be undefined).
    """
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    z = np.asarray(target, dtype=np.float64).reshape(3) - eye
    nz = np.linalg.norm(z)
    if nz < 1e-9:
        raise DataError("look_at: eye and target coincide")
    z /= nz
    up = np.asarray(up, dtype=np.float64).reshape(3)
    x = np.cross(z, up)
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise DataError("look_at: view direction is parallel to the up vector; image x axis undefined")
    x /= nx
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye)


# --------------------------------------------------------------------------- cameras


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics with optional OpenCV radial-tangential distortion (k1, k2, p1, p2[, k3])."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise DataError(f"PinholeCamera: image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise DataError(f"PinholeCamera: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not all(np.isfinite([self.fx, self.fy, self.cx, self.cy])):
            raise DataError("PinholeCamera: intrinsics must be finite")
        if len(self.dist) not in (0, 4, 5, 8):
            raise DataError(f"PinholeCamera: dist needs 0, 4, 5 or 8 coefficients, got {len(self.dist)}")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float) -> PinholeCamera:
        """Square pixels, principal point at the image centre, horizontal field of view in degrees."""
        f = 0.5 * width / np.tan(np.deg2rad(fov_x_deg) / 2)
        return cls(width, height, f, f, width / 2.0, height / 2.0)

    @classmethod
    def from_K(cls, K: ArrayLike, width: int, height: int, dist: ArrayLike = ()) -> PinholeCamera:
        K = np.asarray(K, dtype=np.float64)
        return cls(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                   tuple(float(d) for d in np.asarray(dist).ravel()))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return (self.width, self.height)

    def _dist8(self) -> np.ndarray:
        d = np.zeros(8)
        d[: len(self.dist)] = self.dist
        return d

    def distort_normalized(self, xy: ArrayLike) -> np.ndarray:
        """Apply distortion to normalised coordinates (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        if not self.dist:
            return xy
        k1, k2, p1, p2, k3, k4, k5, k6 = self._dist8()
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalized(self, xy_d: ArrayLike, iterations: int = 20) -> np.ndarray:
        """Invert distortion by fixed-point iteration (as cv2.undistortPoints)."""
        xy_d = np.asarray(xy_d, dtype=np.float64)
        if not self.dist:
            return xy_d
        k1, k2, p1, p2, k3, k4, k5, k6 = self._dist8()
        x, y = xy_d[..., 0].copy(), xy_d[..., 1].copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            icdist = (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3) / (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3)
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xy_d[..., 0] - dx) * icdist
            y = (xy_d[..., 1] - dy) * icdist
        return np.stack([x, y], axis=-1)

    def project(self, points_cam: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Points in the camera frame (..., 3) to pixels (..., 2) and a mask of points with z > 0."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[..., 2]
        valid = z > 1e-9
        zs = np.where(valid, z, 1.0)
        xy = self.distort_normalized(p[..., :2] / zs[..., None])
        uv = np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], axis=-1)
        return uv, valid

    def unproject(self, uv: ArrayLike, depth: ArrayLike) -> np.ndarray:
        """Pixels (..., 2) with z-depth (...) to camera-frame points (..., 3)."""
        uv = np.asarray(uv, dtype=np.float64)
        xy_d = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        xy = self.undistort_normalized(xy_d)
        d = np.asarray(depth, dtype=np.float64)
        return np.concatenate([xy * d[..., None], d[..., None]], axis=-1)

    def pixel_grid(self) -> np.ndarray:
        """Pixel-centre coordinates (H, W, 2): (u + 0.5, v + 0.5)."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([u, v], axis=-1)

    def backproject_depth(self, depth: ArrayLike) -> np.ndarray:
        """Depth image (H, W) metres (0 = none) to camera-frame points (H, W, 3); invalid pixels give z = 0."""
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise DataError(f"backproject_depth: depth shape {depth.shape} != camera size {(self.height, self.width)}")
        return self.unproject(self.pixel_grid(), depth)

    def rays(self) -> np.ndarray:
        """Unit ray directions (H, W, 3) through the pixel centres."""
        d = self.unproject(self.pixel_grid(), np.ones((self.height, self.width)))
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def resized(self, width: int, height: int) -> PinholeCamera:
        """Intrinsics for the same view resampled to (width, height) (pixel-centre consistent)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy,
                       cx=self.cx * sx, cy=self.cy * sy)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> PinholeCamera:
        """Intrinsics of the sub-image [x0, x0 + width) x [y0, y0 + height)."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise DataError(f"cropped: window ({x0}, {y0}, {width}, {height}) outside {self.width}x{self.height}")
        return replace(self, width=width, height=height, cx=self.cx - x0, cy=self.cy - y0)

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "dist": list(self.dist)}

    @classmethod
    def from_dict(cls, d: dict) -> PinholeCamera:
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]),
                   float(d["cy"]), tuple(d.get("dist", ())))


@dataclass(frozen=True)
class FisheyeCamera:
    """Kannala-Brandt fisheye (OpenCV ``cv2.fisheye``): r_d = theta (1 + k1 th^2 + k2 th^4 + k3 th^6 + k4 th^8)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0 or not (self.fx > 0 and self.fy > 0):
            raise DataError(f"FisheyeCamera: invalid size or focal length ({self.width}x{self.height}, {self.fx}, {self.fy})")
        if len(self.k) != 4:
            raise DataError("FisheyeCamera: k needs 4 coefficients")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def _theta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self.k
        t2 = theta * theta
        return theta * (1 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4)

    def project(self, points_cam: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Points (..., 3) to pixels (..., 2); valid where the point is in front (theta < pi/2)."""
        p = np.asarray(points_cam, dtype=np.float64)
        a = p[..., 0] / np.where(np.abs(p[..., 2]) > 1e-12, p[..., 2], 1e-12)
        b = p[..., 1] / np.where(np.abs(p[..., 2]) > 1e-12, p[..., 2], 1e-12)
        r = np.sqrt(a * a + b * b)
        theta = np.arctan(r)
        scale = np.where(r > 1e-12, self._theta_d(theta) / np.maximum(r, 1e-12), 1.0)
        uv = np.stack([self.fx * a * scale + self.cx, self.fy * b * scale + self.cy], axis=-1)
        return uv, p[..., 2] > 1e-9

    def unproject_rays(self, uv: ArrayLike, iterations: int = 20) -> np.ndarray:
        """Pixels (..., 2) to unit rays (..., 3) by Newton iteration on theta_d(theta)."""
        uv = np.asarray(uv, dtype=np.float64)
        a = (uv[..., 0] - self.cx) / self.fx
        b = (uv[..., 1] - self.cy) / self.fy
        theta_d = np.sqrt(a * a + b * b)
        theta = theta_d.copy()
        k1, k2, k3, k4 = self.k
        for _ in range(iterations):
            t2 = theta * theta
            f = self._theta_d(theta) - theta_d
            df = 1 + 3 * k1 * t2 + 5 * k2 * t2**2 + 7 * k3 * t2**3 + 9 * k4 * t2**4
            theta = theta - f / df
        s = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
        return np.stack([a * s, b * s, np.cos(theta)], axis=-1)

    def rays(self) -> np.ndarray:
        """Unit rays (H, W, 3) through the pixel centres."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return self.unproject_rays(np.stack([u, v], axis=-1))


__all__ = [
    "FisheyeCamera",
    "PinholeCamera",
    "axis_angle_to_matrix",
    "compose",
    "inverse",
    "look_at",
    "make_pose",
    "matrix_to_axis_angle",
    "matrix_to_quat",
    "quat_to_matrix",
    "rotation_angle",
    "skew",
    "transform_points",
]
