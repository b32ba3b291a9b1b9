"""The touch camera: a pinhole with its own intrinsics, behind the gel on its axis, looking along it."""

from __future__ import annotations

import numpy as np

from nbs_edge.config import TouchConfig
from nbs_edge.geometry import PinholeCamera, make_pose


def touch_camera(cfg: TouchConfig) -> PinholeCamera:
    """Square ``camera_size_px`` image, field of view ``camera_fov_deg``, principal point centred."""
    n = cfg.camera_size_px
    return PinholeCamera.from_fov(n, n, cfg.camera_fov_deg)


def T_sensor_touch_camera(offset_m: float) -> np.ndarray:
    """Touch camera in the sensor frame [4, 4]: ``offset_m`` behind the gel centre on -z, axes the sensor's."""
    return make_pose(np.eye(3), (0.0, 0.0, -float(offset_m)))
