"""RGB-D sensor model: turns an exact :class:`RenderResult` into what an OAK-D/RealSense reports.

Parameters (``SimSensorConfig``, all documented there). Depth: ``model = "v2"`` (default) is the active
stereo model of ``sensor_stereo.py``; ``"v1"`` the earlier model below, kept so old results reproduce:

- depth noise: z_meas = z + N(0, sigma(z)), sigma(z) = ``depth_noise_base_m`` + ``depth_noise_quadratic`` * z^2
  (the paper's quadratic growth with distance);
- holes (0) where the true depth jumps by more than ``depth_edge_hole_m`` to a 4-neighbour
  (stereo/ToF mixed pixels), where the incidence angle exceeds ``grazing_angle_deg``, and outside
  [``depth_min_m``, ``depth_max_m``];
- quantisation: rounded to multiples of ``depth_quantization_m`` (1 mm), done in float64 then cast,
  so a 16UC1 recording (mm) reproduces the value bit for bit;
- specular objects (``specular_depth``): ``mirror`` reports the depth of the mirror image, i.e. the
  path length camera -> mirror -> reflected surface along the pixel ray (wrong, behind the
  surface), ``hole`` reports 0, ``true`` the surface;
- colour: a per-frame exposure gain 1 + N(0, ``exposure_jitter``) (clipped to +-3 std), then
  additive N(0, ``color_noise_std``) on 0-255 values, rounded to uint8.
"""

from __future__ import annotations

import numpy as np

from nbs_edge.config import SimSensorConfig
from nbs_edge.sims.renderer import RenderResult
from nbs_edge.sims.sensor_stereo import measure_stereo_depth, stereo_std


class RgbdSensorModel:
    """Measured colour (H, W, 3) uint8 and depth (H, W) float32 from an exact render."""

    def __init__(self, cfg: SimSensorConfig | None = None) -> None:
        self.cfg = cfg or SimSensorConfig()

    def depth_std(self, z: np.ndarray | float) -> np.ndarray:
        """Noise std (m) at depth z (m) (v2: the stereo law, without the per-frame bias)."""
        if self.cfg.model == "v2":
            return stereo_std(self.cfg, z)
        z = np.asarray(z, dtype=np.float64)
        return self.cfg.depth_noise_base_m + self.cfg.depth_noise_quadratic * z * z

    def reported_surface_depth(self, gt: RenderResult) -> np.ndarray:
        """Noise-free depth (H, W) float64 the sensor would see: truth, with the specular rule applied."""
        z = gt.depth.astype(np.float64)
        if np.any(gt.specular):
            mode = self.cfg.specular_depth
            if mode == "mirror":
                z = np.where(gt.specular, gt.mirror_depth.astype(np.float64), z)
            elif mode == "hole":
                z = np.where(gt.specular, 0.0, z)
        return z

    def holes(self, z: np.ndarray, gt: RenderResult) -> np.ndarray:
        """Bool (H, W): pixels without a reading (no hit, depth edges, grazing angles, out of range)."""
        c = self.cfg
        hole = (z <= 0) | (z < c.depth_min_m) | (z > c.depth_max_m)
        if c.depth_edge_hole_m > 0:
            pad = np.pad(z, 1, mode="edge")
            jump = np.zeros_like(z)
            for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
                jump = np.maximum(jump, np.abs(pad[dy:dy + z.shape[0], dx:dx + z.shape[1]] - z))
            hole |= jump > c.depth_edge_hole_m
        cos_limit = np.cos(np.deg2rad(c.grazing_angle_deg))
        hole |= gt.cos_incidence < cos_limit
        return hole

    def measure_depth(self, gt: RenderResult, rng: np.random.Generator) -> np.ndarray:
        """Sensor depth (H, W) float32 metres, 0 = no reading."""
        z = self.reported_surface_depth(gt)
        if self.cfg.model == "v2":
            return measure_stereo_depth(self.cfg, z, gt, rng)
        hole = self.holes(z, gt)
        noisy = z + rng.standard_normal(z.shape) * self.depth_std(z)
        q = self.cfg.depth_quantization_m
        if q > 0:
            noisy = np.rint(noisy / q) * q
        noisy = np.where(hole | (noisy <= 0), 0.0, noisy)
        return noisy.astype(np.float32)

    def measure_color(self, gt: RenderResult, rng: np.random.Generator) -> np.ndarray:
        """Sensor colour (H, W, 3) uint8 RGB."""
        c = self.cfg
        gain = 1.0 + float(np.clip(rng.standard_normal(), -3, 3)) * c.exposure_jitter
        v = gt.color_f.astype(np.float64) * 255.0 * gain
        if c.color_noise_std > 0:
            v = v + rng.standard_normal(v.shape) * c.color_noise_std
        return np.clip(np.rint(v), 0, 255).astype(np.uint8)
