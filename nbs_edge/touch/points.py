"""Tactile radial depth -> gel surface points p = d * t along the calibrated fisheye rays, and the contact.

Deformation is how far each ray's gel surface moved in: ``reference - radial`` where the reference
is the no-contact radial depth (the depth model on the reference image, or the gel radius of the
undeformed hemisphere). A pixel is in contact where it lies within ``max_radius_frac`` of the image
circle (the rim is unreliable) and its deformation exceeds ``contact_threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.touch.frames import check_radial_depth


@lru_cache(maxsize=8)
def _rays(camera: FisheyeCamera) -> np.ndarray:
    rays = camera.rays()
    rays.setflags(write=False)
    return rays


def fisheye_rays(camera: FisheyeCamera) -> np.ndarray:
    """Unit rays [H, W, 3] through the pixel centres (cached per camera; read-only)."""
    return _rays(camera)


def image_disc(camera: FisheyeCamera, max_radius_frac: float) -> np.ndarray:
    """[H, W] bool: pixel centres within ``max_radius_frac`` * min(W, H) / 2 of the principal point."""
    u = np.arange(camera.width) + 0.5 - camera.cx
    v = np.arange(camera.height) + 0.5 - camera.cy
    r = np.hypot(u[None, :], v[:, None])
    return r <= max_radius_frac * 0.5 * min(camera.width, camera.height)


@dataclass(frozen=True, eq=False)
class TactilePoints:
    """Gel surface of one touch in the sensor frame."""

    points: np.ndarray  # [H, W, 3] d * t (zero where no reading)
    deformation: np.ndarray  # [H, W] m, reference - radial (0 where either has no reading)
    contact: np.ndarray  # [H, W] bool, in the disc and deformed above the threshold

    @property
    def contact_points(self) -> np.ndarray:
        """[K, 3] sensor-frame points in contact."""
        return self.points[self.contact]


def tactile_points(radial: np.ndarray, reference: np.ndarray | float, camera: FisheyeCamera,
                   contact_threshold: float, max_radius_frac: float = 1.0, sensor: str = "tactile") -> TactilePoints:
    """Points, deformation and contact of one touch (see the module docstring).

    radial [H, W] m; reference [H, W] m or a scalar (the gel radius). DataError on NaN, negative
    values or a shape that is not the camera's, naming ``sensor``.
    """
    d = check_radial_depth(radial, camera, sensor)
    if np.isscalar(reference):
        if not (np.isfinite(reference) and float(reference) > 0):
            raise DataError(f"tactile '{sensor}': reference gel radius must be positive, got {reference}")
        ref = np.full_like(d, float(reference))
    else:
        ref = check_radial_depth(np.asarray(reference), camera, sensor, "reference radial depth")
    read = (d > 0) & (ref > 0)
    deformation = np.where(read, ref - d, 0.0).astype(np.float32)
    contact = read & image_disc(camera, max_radius_frac) & (deformation > contact_threshold)
    points = d[..., None] * fisheye_rays(camera)
    return TactilePoints(points, deformation, contact)


def nth_largest(values: np.ndarray, n: int) -> float:
    """The n-th largest entry (1 = the maximum) of ``values``, 0 when there are fewer than n."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    if flat.size < n or n <= 0:
        return 0.0
    return float(np.partition(flat, flat.size - n)[flat.size - n])
