"""How touches changed the object's geometry (held-out views and the true surface; twins only).

- ``object_depth_error``: |D_hat - D_gt| of a model at one held-out view, on object pixels with ground
  truth (NaN elsewhere); its mean is that view's D-ABS-O.
- ``surface_error``: the mean distance from the object's true surface samples to the nearest Gaussian
  centre with opacity > 0.5 (``forward``), and from the object's Gaussians (object probability and
  opacity > 0.5) to the nearest true surface sample (``reverse``).
- ``ErrorField``: the pre-touch object depth error of every held-out object pixel placed on the true
  surface (back-projected with the true depth). ``top_quartile_fraction``: the share of touches whose
  error there (mean over the field's points within ``radius_m`` of the contact centre) is in the
  field's top quartile, "touches go to the hole-like areas" made a number; touches no held-out view
  sees are not counted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from nbs_edge.geometry import inverse, transform_points
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import object_probability

OPAQUE = 0.5
TOUCH_RADIUS_M = 0.005  # a touch's patch: its error is read within this of the contact centre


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


@dataclass(frozen=True, eq=False)
class ErrorField:
    """Object depth errors placed on the true surface."""

    points: np.ndarray  # [P, 3] base frame
    errors: np.ndarray  # [P] m

    @property
    def top_quartile(self) -> float:
        return float(np.quantile(self.errors, 0.75)) if len(self.errors) else math.nan

    def at(self, point: np.ndarray, radius_m: float = TOUCH_RADIUS_M) -> float:
        """Mean error within ``radius_m`` of ``point`` [3] (NaN when no held-out pixel lies there)."""
        if not len(self.points):
            return math.nan
        idx = cKDTree(self.points).query_ball_point(np.asarray(point, dtype=np.float64), radius_m)
        return float(self.errors[idx].mean()) if idx else math.nan


def error_field(model: Gaussians, views: Sequence[TrainingView], backend: str = "auto") -> ErrorField:
    """The object depth error of ``model`` at every held-out object pixel, on the true surface."""
    pts, errs = [], []
    for v in views:
        e = object_depth_error(model, v, backend)
        rows, cols = np.nonzero(np.isfinite(e))
        if not len(rows):
            continue
        uv = np.stack([cols + 0.5, rows + 0.5], axis=1)
        cam_pts = v.camera.unproject(uv, v.depth.numpy()[rows, cols])
        pts.append(transform_points(v.T_world_camera, cam_pts))
        errs.append(e[rows, cols])
    if not pts:
        return ErrorField(np.zeros((0, 3)), np.zeros(0))
    return ErrorField(np.concatenate(pts), np.concatenate(errs))


def top_quartile_fraction(field: ErrorField, touch_points: Sequence[np.ndarray],
                          radius_m: float = TOUCH_RADIUS_M) -> tuple[float, int]:
    """(share of the seen touches in the top quartile, how many were seen); NaN share when none was."""
    q = field.top_quartile
    at = [field.at(p, radius_m) for p in touch_points]
    seen = [e for e in at if not math.isnan(e)]
    if not seen or math.isnan(q):
        return math.nan, len(seen)
    return float(np.mean([e >= q for e in seen])), len(seen)


def project(view: TrainingView, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels [N, 2] of base-frame points [N, 3] in ``view`` and whether each is in front and in the image."""
    cam_pts = transform_points(inverse(view.T_world_camera), np.asarray(points, dtype=np.float64).reshape(-1, 3))
    uv, front = view.camera.project(cam_pts)
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < view.width) & (uv[:, 1] >= 0) & (uv[:, 1] < view.height)
    return uv, inside
