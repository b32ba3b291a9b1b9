"""DenseTact-like tactile simulator: a hemispherical gel seen from its centre by a fisheye camera.

Sensor frame: origin at the centre of the gel hemisphere (radius R = ``gel_radius_m``), z along
the gel's axis; the fisheye camera (Kannala-Brandt, equidistant, ``fov_deg`` across the image)
sits at the origin looking along +z. Along every pixel ray the undeformed gel surface is at
radial distance R. An object surface closer than R along the ray pushes the gel in: the radial
depth becomes the distance to that surface (a ray that starts inside an object is fully pressed,
down to (1 - ``max_compression``) R), and the deformation R - depth is smoothed by a Gaussian of
``elasticity_px`` (gel elasticity). Pixels outside the gel (theta > 90 degrees) have depth 0.

The image (uint8 RGB) is what the DenseTact network sees: a marker-dotted gel, coloured by the
deformed surface normal (internal RGB lighting, GelSight-style) and darkened where pressed.
:class:`TactileReading` also carries the radial depth, the contact mask and the contact points
in the base frame (ground truth for the touch issue).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from nbs_edge.config import SimTactileConfig
from nbs_edge.geometry import FisheyeCamera, transform_points
from nbs_edge.sims.meshes import rows_times
from nbs_edge.sims.renderer import Renderer, check_pose

GEL_COLOR = np.array([0.82, 0.8, 0.78])
MARKER_COLOR = np.array([0.1, 0.1, 0.12])


@dataclass(frozen=True, eq=False)
class TactileReading:
    """One touch. image [H, W, 3] uint8; radial_depth [H, W] float32 m (0 outside the gel); contact [H, W] bool."""

    image: np.ndarray
    radial_depth: np.ndarray
    contact: np.ndarray
    contact_points_base: np.ndarray  # [K, 3] gel surface points in contact, base frame
    camera: FisheyeCamera
    T_base_sensor: np.ndarray

    @property
    def in_contact(self) -> bool:
        return bool(self.contact.any())


def tactile_camera(cfg: SimTactileConfig) -> FisheyeCamera:
    """Equidistant fisheye whose image circle spans ``fov_deg``."""
    n = cfg.image_size_px
    f = (n / 2) / np.deg2rad(cfg.fov_deg / 2)
    return FisheyeCamera(n, n, f, f, n / 2, n / 2, (0.0, 0.0, 0.0, 0.0))


class SimTactileModel:
    """``sense(renderer, T_base_sensor) -> TactileReading`` against every surface of the renderer's scene."""

    def __init__(self, cfg: SimTactileConfig | None = None) -> None:
        self.cfg = cfg or SimTactileConfig()
        self.camera = tactile_camera(self.cfg)
        rays = self.camera.rays()  # [H, W, 3]
        self._rays = rays.reshape(-1, 3)
        self._on_gel = (rays[..., 2] > 1e-6).reshape(-1)
        theta = np.arccos(np.clip(rays[..., 2], -1, 1))
        phi = np.arctan2(rays[..., 1], rays[..., 0])
        # marker dots on a (theta, phi) lattice of the undeformed gel
        self._markers = ((np.cos(theta * 14) > 0.85) & (np.cos(phi * 12) > 0.85)).reshape(-1)

    def sense(self, renderer: Renderer, T_base_sensor: np.ndarray) -> TactileReading:
        T = check_pose(T_base_sensor, "T_base_sensor")
        c = self.cfg
        R = c.gel_radius_m
        n = self.camera.width
        dirs = rows_times(self._rays, T[:3, :3].T)
        hits = renderer.cast(np.broadcast_to(T[:3, 3], dirs.shape), dirs)
        t = np.where(hits.hit, hits.t, np.inf)
        face_n = np.zeros_like(dirs)
        face_n[hits.hit] = renderer._face_n[hits.face[hits.hit]]
        inside = hits.hit & (np.einsum("ij,ij->i", face_n, dirs) > 0)  # first hit leaves a surface
        t = np.where(inside, 0.0, t)
        depth = np.minimum(R, t)
        depth = np.maximum(depth, (1 - c.max_compression) * R)
        deform = np.where(self._on_gel, R - depth, 0.0).reshape(n, n)
        if c.elasticity_px > 0:
            deform = gaussian_filter(deform, c.elasticity_px, mode="constant")
        deform = np.clip(deform, 0.0, c.max_compression * R)
        on_gel = self._on_gel.reshape(n, n)
        radial = np.where(on_gel, R - deform, 0.0)
        contact = on_gel & (deform > 1e-4 * R)
        pts_s = radial.reshape(-1, 1) * self._rays
        image = self._image(pts_s.reshape(n, n, 3), deform, on_gel)
        pts_base = transform_points(T, pts_s[contact.reshape(-1)])
        return TactileReading(image, radial.astype(np.float32), contact, pts_base, self.camera, T)

    def _image(self, pts: np.ndarray, deform: np.ndarray, on_gel: np.ndarray) -> np.ndarray:
        """Gel image: marker dots, normal-coded colour of the deformed surface, darker where pressed."""
        du = np.gradient(pts, axis=1)
        dv = np.gradient(pts, axis=0)
        nrm = np.cross(du, dv)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
        sphere_n = pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-12)
        nrm = np.where((np.sum(nrm * sphere_n, axis=-1) < 0)[..., None], -nrm, nrm)
        tilt = nrm - sphere_n  # zero for the undeformed gel
        base = np.where(self._markers.reshape(on_gel.shape)[..., None], MARKER_COLOR, GEL_COLOR)
        press = deform / (self.cfg.max_compression * self.cfg.gel_radius_m)
        rgb = base * (1 - 0.35 * press[..., None]) + 0.5 * tilt
        rgb = np.where(on_gel[..., None], np.clip(rgb, 0, 1), 0.0)
        return np.rint(rgb * 255).astype(np.uint8)
