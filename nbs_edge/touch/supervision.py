"""What one touch gives the splat: a depth-only training view and Gaussians at the contact.

- ``contact_seeds``: the contact surface (the vertices of the touch mesh) with its normals, in the base
  frame. Vertex normals are the area-weighted mean of the incident face normals, turned to face the
  sensor (the object's outward normal where the gel rests on it).
- ``touch_view``: the touch camera's depth image as a ``TrainingView`` without an image, valid where the
  mesh covered a pixel, weighted by a Gaussian of the distance to the contact centre
  (``splat.touch_loss.contact_weight``, sigma ``train.losses.touch_sigma_px``).
- ``contact_gaussians``: a subsample of the seeds (one per ``touch.gaussian_spacing_m`` voxel), scales
  from the kNN distance among them (``priors.lifting.knn_scale``), flat along the normal
  (``gaussian_flatness``), colour of the nearest Gaussian of the model, object logit
  ``gaussian_object_logit``, opacity ``gaussian_opacity``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from nbs_edge.config import TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, transform_points
from nbs_edge.priors.lifting import knn_scale, voxel_dedup
from nbs_edge.splat.model import Gaussians, sh_to_rgb
from nbs_edge.splat.touch_loss import contact_weight
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import OBJECT_CHANNEL
from nbs_edge.touch.measure import TouchMeasurement, valid_centre_px


@dataclass(frozen=True, eq=False)
class ContactSeeds:
    """The contact surface of one touch in the base frame."""

    points: np.ndarray  # [K, 3]
    normals: np.ndarray  # [K, 3] unit, outward (towards the sensor)


@dataclass(frozen=True, eq=False)
class ContactGaussians:
    """Activated values for ``Trainer.add_gaussians``."""

    means: Tensor  # [M, 3]
    scales: Tensor  # [M, 3]
    quats: Tensor  # [M, 4] wxyz, local z along the normal
    opacities: Tensor  # [M]
    colors: Tensor  # [M, 3] in [0, 1]
    extras: Tensor  # [M, E]

    def __len__(self) -> int:
        return int(self.means.shape[0])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """[V, 3] unit normals (area-weighted incident face normals) turned to face the point ``towards`` [3]."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.zeros_like(v)
    if len(faces):
        tri = v[faces]
        face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 x area
        for k in range(3):
            np.add.at(n, faces[:, k], face_n)
    flip = np.einsum("ij,ij->i", n, np.asarray(towards, dtype=np.float64) - v) < 0
    n[flip] *= -1
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 1e-18, n / np.maximum(norm, 1e-300), 0.0)


def contact_seeds(m: TouchMeasurement) -> ContactSeeds:
    """The touch mesh's vertices and normals (sensor frame -> base frame)."""
    nrm = vertex_normals(m.mesh.vertices, m.mesh.faces, np.zeros(3))
    keep = np.linalg.norm(nrm, axis=1) > 0.5
    R = m.T_base_sensor[:3, :3]
    return ContactSeeds(transform_points(m.T_base_sensor, m.mesh.vertices[keep]), nrm[keep] @ R.T)


def touch_view(m: TouchMeasurement, name: str, sigma_px: float) -> TrainingView:
    """The depth-only training view of one touch (module docstring); DataError without contact."""
    return depth_view(m.depth, m.valid, m.camera, m.T_base_camera, name, sigma_px)


def depth_view(depth: np.ndarray, valid: np.ndarray, camera: PinholeCamera, T_base_camera: np.ndarray, name: str,
               sigma_px: float) -> TrainingView:
    """A touch view from its touch-camera depth [S, S] and valid mask [S, S] (also how a recorded one is rebuilt)."""
    centre = valid_centre_px(valid)
    if centre is None:
        raise DataError(f"touch view '{name}': the touch camera saw no contact surface")
    weight = contact_weight(camera.height, camera.width, centre, sigma_px)
    return TrainingView(None, camera, T_base_camera, depth=depth, valid_mask=valid, depth_weight=weight, name=name)


def z_to_normal_quats(normals: np.ndarray) -> np.ndarray:
    """wxyz quaternions [N, 4] rotating the local z axis onto each unit normal [N, 3]."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    q = np.stack([1.0 + n[:, 2], -n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)
    q[n[:, 2] < -1 + 1e-9] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def nearest_colors(model: Gaussians, points: np.ndarray) -> np.ndarray:
    """[K, 3] DC colour in [0, 1] of the model's Gaussian nearest each point [K, 3] (grey for an empty model)."""
    if model.num_gaussians == 0:
        return np.full((len(points), 3), 0.5)
    with torch.no_grad():
        means = model.means.detach().double().numpy()
        rgb = sh_to_rgb(model.params["sh0"].detach()[:, 0, :]).clamp(0, 1).double().numpy()
    _, idx = cKDTree(means).query(points, k=1)
    return rgb[idx]


def contact_gaussians(seeds: ContactSeeds, model: Gaussians, cfg: TouchConfig) -> ContactGaussians:
    """Gaussians at the contact (module docstring); ``model`` gives the colours and the extra channels."""
    if model.num_extras <= OBJECT_CHANNEL:
        raise DataError(f"contact Gaussians: the model has {model.num_extras} extra channels, needs the object "
                        f"logit in channel {OBJECT_CHANNEL}")
    keep = voxel_dedup(seeds.points, cfg.gaussian_spacing_m)
    pts, nrm = seeds.points[keep], seeds.normals[keep]
    m = len(pts)
    s = knn_scale(pts, cfg.gaussian_knn)
    scales = np.stack([s, s, cfg.gaussian_flatness * s], axis=1)
    extras = np.zeros((m, model.num_extras))
    extras[:, OBJECT_CHANNEL] = cfg.gaussian_object_logit
    quats = z_to_normal_quats(nrm) if m else np.zeros((0, 4))
    return ContactGaussians(torch.tensor(pts, dtype=torch.float32), torch.tensor(scales, dtype=torch.float32),
                            torch.tensor(quats, dtype=torch.float32), torch.full((m,), cfg.gaussian_opacity),
                            torch.tensor(nearest_colors(model, pts), dtype=torch.float32),
                            torch.tensor(extras, dtype=torch.float32))
