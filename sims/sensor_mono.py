"""Monocular depth simulator: Depth-Anything-like relative inverse depth with per-segment affine errors.

For view truth (true depth z, instance ids; :class:`ViewTruth`) the output is::

    inv = k / D,   D = s_i * z + t_i  on the pixels of instance i (every surface: objects, table, walls)

blurred by a Gaussian of ``blur_sigma_px`` and multiplied by 1 + N(0, ``noise_std``), where
s_i = 1 + N(0, ``scale_std``) and t_i = N(0, ``shift_std_m``) are drawn per segment and per view
(seeded by ``ViewTruth.seed``) and k is a per-view scale (relative output: max(inv) = 1).
So ``1 / inv`` is, inside each segment, an exact affine function of metric depth, but with a
different (s_i, t_i) per segment: a per-mask least-squares fit recovers it, a single global fit
cannot. Pixels with no surface take ``far_m``. The output is always finite and positive.

That is model ``"v1"``, kept so old results reproduce; an aligner that fits one affine map per mask
inverts it exactly. Model ``"v2"`` (default) adds what monocular networks do and no per-mask affine
fit can undo:

- smooth warps inside each segment: s_i becomes s_i (1 + ``warp_std`` * w_i(u, v)), w_i a unit-variance
  Gaussian field of correlation length ``warp_length`` * image width, drawn per segment;
- per-view drift: D *= exp(N(0, ``view_scale_std``));
- depth-edge bleeding: within ``edge_bleed_px`` of a depth edge (relative step > ``edge_jump``) the inverse
  depth is blended with its blur over ``edge_bleed_px`` (weight exp(-d^2 / 2 sigma^2) at distance d);
- an affine-in-disparity error: inv += shift * median(inv), shift ~ N(0, ``disparity_shift_std``), so
  1 / inv is no longer affine in depth even inside a segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter

from nbs_edge.config import SimMonoDepthConfig
from nbs_edge.errors import DataError
from nbs_edge.sims.sensor_stereo import unit_field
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
        """D (H, W) float64: per-segment affine depth (v2: warped, drifted) before inversion, blur and noise."""
        c = self.cfg
        z = np.where(view.depth > 0, view.depth.astype(np.float64), c.far_m)
        D = z.copy()
        v2 = c.model == "v2"
        rng = np.random.default_rng([view.seed, 0x30D2])
        length = c.warp_length * view.shape[1]
        for e in self.segment_errors(view):
            sel = view.instances == e.instance_id
            scale = e.scale
            if v2 and c.warp_std > 0:
                scale = e.scale * (1.0 + c.warp_std * unit_field(view.shape, length, rng)[sel])
            D[sel] = scale * z[sel] + e.shift
        if v2 and c.view_scale_std > 0:
            D *= float(np.exp(c.view_scale_std * np.random.default_rng([view.seed, 0x30D3]).standard_normal()))
        return np.maximum(D, MIN_DEPTH_M)

    def _bleed(self, inv: np.ndarray, view: ViewTruth) -> np.ndarray:
        """Blend the inverse depth with its blur near depth edges (v2)."""
        sigma = self.cfg.edge_bleed_px
        z = np.where(view.depth > 0, view.depth.astype(np.float64), self.cfg.far_m)
        pad = np.pad(z, 1, mode="edge")
        step = np.zeros_like(z)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            nb = pad[dy:dy + z.shape[0], dx:dx + z.shape[1]]
            step = np.maximum(step, np.abs(nb - z) / np.minimum(nb, z))
        edge = step > self.cfg.edge_jump
        if sigma <= 0 or not edge.any():
            return inv
        d = distance_transform_edt(~edge)
        w = np.exp(-0.5 * (d / sigma) ** 2)
        return (1.0 - w) * inv + w * gaussian_filter(inv, sigma, mode="nearest")

    def predict(self, rgb: np.ndarray | None, view: ViewTruth) -> np.ndarray:
        """Relative inverse depth (H, W) float32 in (0, 1]. ``rgb`` (H, W, 3) only fixes the shape check."""
        if rgb is not None and np.shape(rgb)[:2] != view.shape:
            raise DataError(f"SimMonoDepth.predict: rgb shape {np.shape(rgb)} does not match the view {view.shape}")
        inv = 1.0 / self.distorted_depth(view)
        if self.cfg.model == "v2":
            inv = self._bleed(inv, view)
            shift = self.cfg.disparity_shift_std * float(np.random.default_rng([view.seed, 0x30D4]).standard_normal())
            inv = np.maximum(inv + shift * float(np.median(inv)), 1e-3 * float(inv.max()))
        if self.cfg.blur_sigma_px > 0:
            inv = gaussian_filter(inv, self.cfg.blur_sigma_px, mode="nearest")
        if self.cfg.noise_std > 0:
            rng = np.random.default_rng([view.seed, 0x30D1])
            inv = inv * np.clip(1.0 + self.cfg.noise_std * rng.standard_normal(inv.shape), 0.5, 1.5)
        inv = inv / inv.max()
        return inv.astype(np.float32)
