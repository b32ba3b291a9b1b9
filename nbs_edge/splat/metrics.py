"""Evaluation metrics (NBS_PIPELINE.md "Evaluation protocol") on held-out views.

PSNR uses data range 1 with renders clamped to [0, 1]; SSIM the 11x11 / sigma 1.5 Gaussian window;
D-ABS is the mean |D_hat - D_gt| over pixels with ground truth, D-ABS-O the same inside the object
mask. LPIPS runs only with a local TorchScript weights file (never downloaded); otherwise it is
reported as ``"skipped"``. ``surface_error`` compares the model's opaque Gaussian centres with
samples of the object's true surface (both directions).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.losses import depth_valid, ssim

SKIPPED = "skipped"


def psnr(pred: Tensor, target: Tensor) -> float:
    """PSNR (dB, data range 1) of images [H, W, C]; ``pred`` is clamped to [0, 1]; inf if identical."""
    if pred.shape != target.shape:
        raise DataError(f"psnr: shapes differ {tuple(pred.shape)} vs {tuple(target.shape)}")
    mse = float(((pred.detach().clamp(0, 1) - target) ** 2).mean())
    return math.inf if mse <= 0 else -10.0 * math.log10(mse)


def ssim_metric(pred: Tensor, target: Tensor) -> float:
    """Mean SSIM of images [H, W, C] (``pred`` clamped to [0, 1])."""
    with torch.no_grad():
        return float(ssim(pred.clamp(0, 1), target))


def d_abs(pred_depth: Tensor, gt_depth: Tensor, mask: Tensor | None = None) -> float:
    """Mean |D_hat - D_gt| (m) over pixels with ground truth (gt > 0) [and inside ``mask``]; NaN if none."""
    valid = depth_valid(gt_depth, mask)
    if not bool(valid.any()):
        return math.nan
    return float((pred_depth.detach()[valid] - gt_depth[valid]).abs().mean())


def d_abs_o(pred_depth: Tensor, gt_depth: Tensor, object_mask: Tensor) -> float:
    """D-ABS restricted to the object mask [H, W] (> 0.5 counts as object)."""
    return d_abs(pred_depth, gt_depth, object_mask > 0.5)


@dataclass(frozen=True)
class SurfaceError:
    """Distances (m) between an object's true surface and a model's opaque Gaussian centres."""

    to_model_m: float  # mean over surface samples of the distance to the nearest opaque centre (holes)
    to_surface_m: float  # mean over opaque centres in the object's region of the distance to the surface (floaters)
    symmetric_m: float  # (to_model_m + to_surface_m) / 2, the figure reported as "surface error" (to_model_m
    # alone when no opaque centre lies in the object's region)
    gaussians: int  # opaque centres in the object's region

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _nearest_distances(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[Q] distance from each query [Q, 3] to its nearest point [P, 3] (kd-tree)."""
    from scipy.spatial import cKDTree

    return cKDTree(points).query(queries, k=1)[0]


def surface_error(means: Tensor | np.ndarray, opacities: Tensor | np.ndarray, surface: np.ndarray,
                  min_opacity: float = 0.5, region_margin_m: float = 0.02, ground_z: float | None = None,
                  ground_margin_m: float = 0.005) -> SurfaceError:
    """Surface error of a model against an object's true surface samples.

    means: [N, 3] Gaussian centres, opacities: [N] activated (world frame, m); surface: [M, 3] samples of the
    object's surface (``TouchTruth.object_points``). Only centres with opacity > ``min_opacity`` count.
    ``to_model_m``: mean over the samples of the distance to the nearest such centre. ``to_surface_m``: mean
    over the centres inside the samples' bounding box grown by ``region_margin_m`` (and, with ``ground_z``, more
    than ``ground_margin_m`` above the support plane the object stands on, whose Gaussians are right) of the
    distance to the nearest sample (NaN when there is none). Every figure is NaN without any opaque centre.
    """
    m = np.asarray(means.detach().cpu() if isinstance(means, Tensor) else means, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(opacities.detach().cpu() if isinstance(opacities, Tensor) else opacities,
                   dtype=np.float64).reshape(-1)
    pts = np.asarray(surface, dtype=np.float64).reshape(-1, 3)
    if m.shape[0] != o.shape[0]:
        raise DataError(f"surface_error: {m.shape[0]} means but {o.shape[0]} opacities")
    if pts.shape[0] == 0:
        raise DataError("surface_error: no surface samples")
    opaque = m[o > min_opacity]
    to_model = float(_nearest_distances(pts, opaque).mean()) if len(opaque) else math.nan
    lo, hi = pts.min(0) - region_margin_m, pts.max(0) + region_margin_m
    near = opaque[np.all((opaque >= lo) & (opaque <= hi), axis=1)]
    if ground_z is not None:
        near = near[near[:, 2] > ground_z + ground_margin_m]
    to_surface = float(_nearest_distances(near, pts).mean()) if len(near) else math.nan
    sym = to_model if math.isnan(to_surface) else (to_model + to_surface) / 2  # NaN without any opaque centre
    return SurfaceError(to_model, to_surface, sym, int(len(near)))


class Lpips:
    """LPIPS from a local TorchScript file: ``module(a, b) -> distance`` with images [1, 3, H, W] in [-1, 1].

    ``Lpips(None)`` (or a missing file) is a scorer that reports ``"skipped"``.
    """

    def __init__(self, weights_path: str | Path | None = None) -> None:
        self.module = None
        self.reason = "no LPIPS weights file configured"
        if weights_path is not None:
            p = Path(weights_path)
            if not p.is_file():
                self.reason = f"LPIPS weights file not found: {p}"
            else:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", DeprecationWarning)
                        self.module = torch.jit.load(str(p), map_location="cpu").eval()
                except Exception as exc:  # noqa: BLE001 - any load failure means "cannot score"
                    raise DataError(f"LPIPS: cannot load TorchScript weights {p}: {exc}") from None

    @property
    def available(self) -> bool:
        return self.module is not None

    def __call__(self, pred: Tensor, target: Tensor) -> float | str:
        """LPIPS of images [H, W, 3] in [0, 1], or ``"skipped"``."""
        if self.module is None:
            return SKIPPED
        a = pred.detach().clamp(0, 1).permute(2, 0, 1)[None] * 2 - 1
        b = target.detach().permute(2, 0, 1)[None] * 2 - 1
        with torch.no_grad():
            return float(self.module(a, b).mean())


def evaluate(model, views: Sequence, gt_depths: Sequence[Tensor | None] | None = None,
             lpips: Lpips | None = None, backend: str = "auto", background: Tensor | None = None) -> dict:
    """Render ``model`` (a Gaussians) at held-out ``views`` (TrainingView) and average the metrics.

    gt_depths: ground-truth depth per view for D-ABS (default: each view's ``depth``). Returns
    ``{"psnr", "ssim", "lpips", "d_abs", "d_abs_o", "views", "per_view": [...]}``; ``lpips`` is
    ``"skipped"`` without weights, depth metrics NaN without ground truth.
    """
    lpips = lpips or Lpips(None)
    per_view = []
    with torch.no_grad():
        for i, view in enumerate(views):
            out = model.render(view.raster_camera, background=background, extras=False, backend=backend)
            rgb = out.color[..., :3]
            gt = gt_depths[i] if gt_depths is not None else view.depth
            row = {"name": view.name, "psnr": psnr(rgb, view.image), "ssim": ssim_metric(rgb, view.image),
                   "lpips": lpips(rgb, view.image), "d_abs": math.nan, "d_abs_o": math.nan}
            if gt is not None:
                row["d_abs"] = d_abs(out.depth_normalized, gt)
                if view.object_mask is not None:
                    row["d_abs_o"] = d_abs_o(out.depth_normalized, gt, view.object_mask)
            per_view.append(row)

    def mean(key: str) -> float | str:
        vals = [r[key] for r in per_view]
        if any(v == SKIPPED for v in vals):
            return SKIPPED
        finite = [v for v in vals if not math.isnan(v)]
        return sum(finite) / len(finite) if finite else math.nan

    return {"psnr": mean("psnr"), "ssim": mean("ssim"), "lpips": mean("lpips") if per_view else SKIPPED,
            "lpips_note": "" if lpips.available else lpips.reason, "d_abs": mean("d_abs"),
            "d_abs_o": mean("d_abs_o"), "views": len(per_view), "per_view": per_view}
