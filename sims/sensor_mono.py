"""Monocular depth simulator: Depth-Anything-like relative inverse depth with per-segment affine errors.

For view truth (true depth z, instance ids; :class:`ViewTruth`) the output is::

    inv = k / D,   D = s_i * z + t_i  on the pixels of instance i (every surface: objects, table, walls)

blurred by a Gaussian of ``blur_sigma_px`` and multiplied by 1 + N(0, ``noise_std``), where
s_i = 1 + N(0, ``scale_std``) and t_i = N(0, ``shift_std_m``) are drawn per segment and per view
(seeded by ``ViewTruth.seed``) and k is a per-view scale (relative output: max(inv) = 1).
So ``1 / inv`` is, inside each segment, an exact affine function of metric depth, but with a
different (s_i, t_i) per segment: a per-mask least-squares fit recovers it, a single global fit
cannot. Pixels with no surface take ``far_m``. The output is smooth and shape-correct (it is
the true geometry up to the per-segment affine map) and always finite and positive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from nbs_edge.config import SimMonoDepthConfig
from nbs_edge.errors import DataError
from nbs_edge.sims.view_truth import ViewTruth

MIN_DEPTH_M = 0.02


@dataclass(frozen=True)
class SegmentAffine:
    """The error of one segment: D = scale * z + shift (m)."""

    instance_id: int
    scale: float
    shift: float


class SimMonoDepth:
    """``predict(rgb, view) -> inverse depth [H, W] float32``; needs ``view.depth``, ``view.instances``, ``view.seed``."""

    def __init__(self, cfg: SimMonoDepthConfig | None = None) -> None:
        self.cfg = cfg or SimMonoDepthConfig()

    def segment_errors(self, view: ViewTruth) -> list[SegmentAffine]:
        """The (s_i, t_i) drawn for every instance id present in the view, sorted by id."""
        rng = np.random.default_rng([view.seed, 0x30D0])
        ids = np.unique(view.instances)
        out = []
        for i in ids:  # one draw per id in sorted order, so equal seeds give equal errors
            s = 1.0 + self.cfg.scale_std * float(rng.standard_normal())
            t = self.cfg.shift_std_m * float(rng.standard_normal())
            out.append(SegmentAffine(int(i), max(s, 0.2), t))
        return out

    def distorted_depth(self, view: ViewTruth) -> np.ndarray:
        """D (H, W) float64: per-segment affine depth before inversion, blur and noise."""
        z = np.where(view.depth > 0, view.depth.astype(np.float64), self.cfg.far_m)
        D = z.copy()
        for e in self.segment_errors(view):
            sel = view.instances == e.instance_id
            D[sel] = e.scale * z[sel] + e.shift
        return np.maximum(D, MIN_DEPTH_M)

    def predict(self, rgb: np.ndarray | None, view: ViewTruth) -> np.ndarray:
        """Relative inverse depth (H, W) float32 in (0, 1]. ``rgb`` (H, W, 3) only fixes the shape check."""
        if rgb is not None and np.shape(rgb)[:2] != view.shape:
            raise DataError(f"SimMonoDepth.predict: rgb shape {np.shape(rgb)} does not match the view {view.shape}")
        inv = 1.0 / self.distorted_depth(view)
        if self.cfg.blur_sigma_px > 0:
            inv = gaussian_filter(inv, self.cfg.blur_sigma_px, mode="nearest")
        if self.cfg.noise_std > 0:
            rng = np.random.default_rng([view.seed, 0x30D1])
            inv = inv * np.clip(1.0 + self.cfg.noise_std * rng.standard_normal(inv.shape), 0.5, 1.5)
        inv = inv / inv.max()
        return inv.astype(np.float32)
