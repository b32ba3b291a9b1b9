"""How touches changed the object's geometry (held-out views and the true surface; twins only).

- ``object_depth_error``: |D_hat - D_gt| of a model at one held-out view, on object pixels with ground
  truth (NaN elsewhere); its mean is that view's D-ABS-O.
- ``surface_error``: the mean distance from the object's true surface samples to the nearest Gaussian
  centre with opacity > 0.5 (``forward``), and from the object's Gaussians (object probability and
  opacity > 0.5) to the nearest true surface sample (``reverse``).
- ``local_errors``: the object depth error of a model at surface points, each seen by a probe camera
  ``PROBE_DISTANCE_M`` out along its normal (the true depth and object mask rendered there by the caller's
  ``ProbeTruth``), averaged over the central ``PROBE_WINDOW_PX`` pixels (about a touch patch).
  ``top_quartile_fraction``: the share of touches whose pre-touch local error is in the top quartile of
  the local errors at area-uniform samples of the true object surface: "touches go to the hole-like
  areas" made a number.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from scipy.spatial import cKDTree

from nbs_edge.geometry import PinholeCamera, inverse, look_at, transform_points
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import object_probability

OPAQUE = 0.5
PROBE_DISTANCE_M = 0.2
PROBE_WINDOW_PX = 7  # of a 32 px, 12 deg probe: about 9 mm at 0.2 m, a touch patch
PROBE_SIZE_PX, PROBE_FOV_DEG = 32, 12.0
ProbeTruth = Callable[[np.ndarray], TrainingView]  # T_world_camera -> a view with the true depth and object mask


def object_depth_error(model: Gaussians, view: TrainingView, backend: str = "auto") -> np.ndarray:
    """[H, W] float64 |rendered depth - true depth| on object pixels with true depth > 0, NaN elsewhere."""
    with torch.no_grad():
        out = model.render(view.raster_camera, extras=False, backend=backend)
    d = out.depth_normalized.double().numpy()
    gt = view.depth.double().numpy() if view.depth is not None else np.zeros_like(d)
    obj = view.object_mask.numpy() > 0.5 if view.object_mask is not None else np.zeros(d.shape, bool)
    return np.where(obj & (gt > 0), np.abs(d - gt), np.nan)


def surface_error(model: Gaussians, truth_points: np.ndarray) -> tuple[float, float]:
    """(forward, reverse) mean distances in metres (module docstring); NaN where a side is empty."""
    pts = np.asarray(truth_points, dtype=np.float64).reshape(-1, 3)
    with torch.no_grad():
        opaque = model.opacities.detach() > OPAQUE
        means = model.means.detach().double()
        obj = opaque & (object_probability(model) > OPAQUE) if model.num_extras else opaque
        centres, obj_centres = means[opaque].numpy(), means[obj].numpy()
    forward = float(cKDTree(centres).query(pts)[0].mean()) if len(centres) and len(pts) else math.nan
    reverse = float(cKDTree(pts).query(obj_centres)[0].mean()) if len(obj_centres) and len(pts) else math.nan
    return forward, reverse


def probe_camera() -> PinholeCamera:
    """The probe's pinhole: ``PROBE_SIZE_PX`` square, ``PROBE_FOV_DEG`` across."""
    return PinholeCamera.from_fov(PROBE_SIZE_PX, PROBE_SIZE_PX, PROBE_FOV_DEG)


def probe_pose(point: np.ndarray, normal: np.ndarray, distance_m: float = PROBE_DISTANCE_M) -> np.ndarray:
    """T_world_camera [4, 4] of a probe camera ``distance_m`` out along ``normal`` [3], looking back at ``point`` [3]."""
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    up = (0.0, 0.0, 1.0) if abs(n[2]) < 0.95 else (1.0, 0.0, 0.0)
    return look_at(np.asarray(point, dtype=np.float64) + distance_m * n, point, up)


def probe_error(model: Gaussians, view: TrainingView, window_px: int = PROBE_WINDOW_PX, backend: str = "auto") -> float:
    """Mean object depth error in the central ``window_px`` square of a probe view (NaN: no object pixel there)."""
    e = object_depth_error(model, view, backend)
    h, w = e.shape
    r0, c0 = (h - window_px) // 2, (w - window_px) // 2
    win = e[r0:r0 + window_px, c0:c0 + window_px]
    return float(np.nanmean(win)) if np.isfinite(win).any() else math.nan


def local_errors(model: Gaussians, points: np.ndarray, normals: np.ndarray, truth: ProbeTruth,
                 backend: str = "auto") -> np.ndarray:
    """[N] the model's object depth error at surface points [N, 3] seen along their normals [N, 3]: the probe
    view of each (``truth(T_world_camera)``: the true depth and object mask there) read in its central window."""
    return np.array([probe_error(model, truth(probe_pose(p, n)), backend=backend)
                     for p, n in zip(np.asarray(points), np.asarray(normals), strict=True)])


def top_quartile_fraction(touch_errors: np.ndarray, reference_errors: np.ndarray) -> float:
    """Share of the touches whose local error is at least the top-quartile threshold of the errors at reference
    surface samples (NaN entries are not counted; NaN when nothing is left)."""
    t = np.asarray(touch_errors, dtype=np.float64)
    ref = np.asarray(reference_errors, dtype=np.float64)
    t, ref = t[np.isfinite(t)], ref[np.isfinite(ref)]
    if not len(t) or not len(ref):
        return math.nan
    return float(np.mean(t >= np.quantile(ref, 0.75)))


def project(view: TrainingView, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels [N, 2] of base-frame points [N, 3] in ``view`` and whether each is in front and in the image."""
    cam_pts = transform_points(inverse(view.T_world_camera), np.asarray(points, dtype=np.float64).reshape(-1, 3))
    uv, front = view.camera.project(cam_pts)
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < view.width) & (uv[:, 1] >= 0) & (uv[:, 1] < view.height)
    return uv, inside
