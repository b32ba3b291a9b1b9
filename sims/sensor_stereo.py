"""Depth error model v2: an active stereo camera (RealSense D435 / OAK-D like), ``SimSensorConfig.model = "v2"``.

From the exact depth z (after the specular rule of ``RgbdSensorModel``), per frame:

- per-frame bias: z' = z (1 + b_s) + b_o, b_s ~ N(0, ``frame_bias_scale_std``), b_o ~ N(0, ``frame_bias_offset_m``);
- stereo noise: sigma_z = z^2 sigma_d / (f b) (``disparity_noise_px``, ``stereo_focal_px`` of the native depth
  image, ``stereo_baseline_m``), a share ``noise_correlated_fraction`` of its variance spatially correlated
  (white noise smoothed over ``noise_correlation_px``, rescaled to unit variance; block matching);
- depth edges (a step > ``edge_jump_m`` to a 4-neighbour, widened by ``edge_band_px``): mixed pixels, each a
  flying pixel (``flying_pixel_fraction``: uniformly between the nearest and farthest true depth around it)
  or a hole;
- dropout (holes in blobs of ``dropout_blob_px``): on dark surfaces (luminance of the clean colour below
  ``dropout_dark_luminance``, probability rising to ``dropout_dark`` on black), at grazing incidence
  (probability rising linearly in cos from ``dropout_grazing_start_deg`` to 1 at ``grazing_angle_deg``), on
  specular surfaces (``dropout_specular``);
- holes outside [``depth_min_m``, ``depth_max_m``]; rounding to ``depth_quantization_m``.

The dropout probability p is met by thresholding a smoothed Gaussian field mapped to a uniform marginal,
so the hole fraction is p while holes cluster.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, gaussian_filter, maximum_filter, minimum_filter
from scipy.special import ndtr

from nbs_edge.config import SimSensorConfig
from nbs_edge.sims.renderer import RenderResult

LUMA = np.array([0.299, 0.587, 0.114])


def stereo_std(cfg: SimSensorConfig, z: np.ndarray | float) -> np.ndarray:
    """sigma_z (m) at depth z (m): z^2 sigma_d / (f b)."""
    z = np.asarray(z, dtype=np.float64)
    return z * z * cfg.disparity_noise_px / (cfg.stereo_focal_px * cfg.stereo_baseline_m)


def unit_field(shape: tuple[int, int], sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean unit-variance Gaussian field smoothed over ``sigma_px`` (white when 0)."""
    white = rng.standard_normal(shape)
    if sigma_px <= 0:
        return white
    f = gaussian_filter(white, sigma_px, mode="reflect")
    return f / max(float(f.std()), 1e-12)


def depth_edges(z: np.ndarray, jump_m: float, band_px: int) -> np.ndarray:
    """Bool (H, W): pixels with a 4-neighbour more than ``jump_m`` away in depth (no hit = far), widened."""
    zz = np.where(z > 0, z, 1e3)
    pad = np.pad(zz, 1, mode="edge")
    jump = np.zeros_like(zz)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        jump = np.maximum(jump, np.abs(pad[dy:dy + z.shape[0], dx:dx + z.shape[1]] - zz))
    edge = jump > jump_m
    return binary_dilation(edge, iterations=band_px) if band_px > 0 and edge.any() else edge


def dropout_probability(cfg: SimSensorConfig, gt: RenderResult) -> np.ndarray:
    """P(no reading) (H, W) from darkness, grazing incidence and specularity (module docstring)."""
    lum = gt.color_f.astype(np.float64) @ LUMA
    p = np.zeros(lum.shape)
    if cfg.dropout_dark_luminance > 0:
        p += cfg.dropout_dark * np.clip(1.0 - lum / cfg.dropout_dark_luminance, 0.0, 1.0)
    c0 = np.cos(np.deg2rad(cfg.dropout_grazing_start_deg))
    c1 = np.cos(np.deg2rad(cfg.grazing_angle_deg))
    if c0 > c1:
        p += np.clip((c0 - gt.cos_incidence.astype(np.float64)) / (c0 - c1), 0.0, 1.0)
    p += cfg.dropout_specular * gt.specular
    return np.clip(p, 0.0, 1.0)


def measure_stereo_depth(cfg: SimSensorConfig, z: np.ndarray, gt: RenderResult, rng: np.random.Generator
                         ) -> np.ndarray:
    """Sensor depth (H, W) float32 (0 = no reading) from the noise-free reported depth z (H, W) float64."""
    hit = z > 0
    scale = 1.0 + cfg.frame_bias_scale_std * float(rng.standard_normal())
    offset = cfg.frame_bias_offset_m * float(rng.standard_normal())
    c = cfg.noise_correlated_fraction
    e = np.sqrt(1.0 - c) * rng.standard_normal(z.shape)
    if c > 0:
        e = e + np.sqrt(c) * unit_field(z.shape, cfg.noise_correlation_px, rng)
    noisy = z * scale + offset + stereo_std(cfg, z) * e
    edge = depth_edges(z, cfg.edge_jump_m, cfg.edge_band_px) & hit
    fly = edge & (rng.random(z.shape) < cfg.flying_pixel_fraction)
    z_near = minimum_filter(np.where(hit, z, np.inf), size=3, mode="nearest")[fly]  # finite: fly is on a hit
    z_far = maximum_filter(np.where(hit, z, 0.0), size=3, mode="nearest")[fly]
    mix = rng.random(z.shape)[fly]
    noisy[fly] = z_near + mix * (z_far - z_near)
    drop = ndtr(unit_field(z.shape, cfg.dropout_blob_px, rng)) < dropout_probability(cfg, gt)
    hole = ~hit | (z < cfg.depth_min_m) | (z > cfg.depth_max_m) | (edge & ~fly) | drop
    q = cfg.depth_quantization_m
    if q > 0:
        noisy = np.rint(noisy / q) * q
    return np.where(hole | (noisy <= 0), 0.0, noisy).astype(np.float32)
