"""One touch from radial depth to supervision: points, contact, mesh, touch-camera depth image.

    radial depth (+ no-contact reference) --fisheye rays--> points p = d t  --contact filter-->
    grid mesh (long edges dropped) --z-buffer--> touch camera depth [S, S] + valid mask

Everything stays in the sensor frame until the end; ``T_base_sensor`` places the result in the
base frame (contact points, the touch camera pose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.config import TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera, inverse, transform_points
from nbs_edge.touch.camera import T_sensor_touch_camera, touch_camera
from nbs_edge.touch.mesh import TriangleMesh, grid_mesh
from nbs_edge.touch.points import TactilePoints, tactile_points
from nbs_edge.touch.raster import rasterize_mesh


@dataclass(frozen=True, eq=False)
class TouchMeasurement:
    """What one touch yields for training and recording."""

    radial_depth: np.ndarray  # [H, W] m
    points: TactilePoints  # sensor frame
    mesh: TriangleMesh  # sensor frame
    camera: PinholeCamera  # the touch camera
    T_base_camera: np.ndarray  # [4, 4] touch camera pose
    depth: np.ndarray  # [S, S] float32 z-depth in the touch camera (0 = no contact surface)
    valid: np.ndarray  # [S, S] bool
    T_base_sensor: np.ndarray  # [4, 4]

    @property
    def in_contact(self) -> bool:
        return bool(self.valid.any())

    @property
    def contact_points_base(self) -> np.ndarray:
        """[K, 3] contact points in the base frame."""
        return transform_points(self.T_base_sensor, self.points.contact_points)

    def contact_centre_px(self) -> tuple[float, float] | None:
        """(u, v) centroid of the valid touch-camera pixels (None without contact)."""
        return valid_centre_px(self.valid)


def valid_centre_px(valid: np.ndarray) -> tuple[float, float] | None:
    """(u, v) centroid of the true pixels of ``valid`` [H, W] (pixel centres at +0.5; None if there are none)."""
    if not np.any(valid):
        return None
    v, u = np.nonzero(valid)
    return float(u.mean() + 0.5), float(v.mean() + 0.5)


def measure_touch(radial: np.ndarray, reference: np.ndarray | float, fisheye: FisheyeCamera,
                  T_base_sensor: np.ndarray, cfg: TouchConfig, sensor: str = "tactile") -> TouchMeasurement:
    """The touch-camera depth of one touch (module docstring). ``reference``: no-contact radial depth
    [H, W] or the gel radius. DataError (naming ``sensor``) on NaN/negative depth or wrong shapes."""
    T = np.asarray(T_base_sensor, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DataError(f"tactile '{sensor}': T_base_sensor must be a finite 4x4 pose")
    pts = tactile_points(radial, reference, fisheye, cfg.contact_threshold, cfg.max_radius_frac, sensor)
    mesh = grid_mesh(pts.points, pts.contact, cfg.mesh_max_edge_m)
    T_sensor_cam = T_sensor_touch_camera(cfg.camera_offset_m)
    camera = touch_camera(cfg)
    depth, valid = rasterize_mesh(transform_points(inverse(T_sensor_cam), mesh.vertices), mesh.faces, camera)
    return TouchMeasurement(np.asarray(radial, np.float32), pts, mesh, camera, T @ T_sensor_cam, depth, valid, T)
