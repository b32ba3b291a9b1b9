"""The contact monitor's measure: how deeply a tactile frame is pressed, against a no-contact reference.

Deformation map = reference radial depth - radial depth (inside the ``max_radius_frac`` disc, where
both have a reading), smoothed by a 1 px Gaussian so that per-pixel network noise does not count
as a press; the frame's deformation is the ``contact_min_pixels``-th largest value of that map.
Contact = deformation above ``touch.contact_threshold``.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from nbs_edge.config import TouchConfig
from nbs_edge.hal.readings import TactileFrame
from nbs_edge.touch.depth_model import TactileDepth
from nbs_edge.touch.frames import check_radial_depth, check_tactile_frame
from nbs_edge.touch.points import image_disc, nth_largest

SMOOTH_PX = 1.0


class ContactMeter:
    """Deformation of tactile frames against one reference frame (through the depth model)."""

    def __init__(self, depth: TactileDepth, reference: TactileFrame, cfg: TouchConfig) -> None:
        self.depth = depth
        self.cfg = cfg
        self.reference = reference
        self.camera = check_tactile_frame(reference)
        self.sensor = reference.provenance.device_id
        self.reference_depth = self._predict(reference, None)
        self._disc = image_disc(self.camera, cfg.max_radius_frac)

    def _predict(self, frame: TactileFrame, reference: TactileFrame | None) -> np.ndarray:
        d = self.depth.predict(frame, reference if self.depth.needs_reference else None)
        return check_radial_depth(d, self.camera, self.sensor)

    def radial_depth(self, frame: TactileFrame) -> np.ndarray:
        """Radial depth [H, W] of ``frame`` (DataError for another calibration, a wrong size, NaN or negatives)."""
        check_tactile_frame(frame, self.camera)
        return self._predict(frame, self.reference)

    def deformation(self, radial: np.ndarray) -> float:
        """The frame's deformation (m) from its radial depth (module docstring)."""
        ref = self.reference_depth
        read = self._disc & (radial > 0) & (ref > 0)
        d = np.where(read, ref - radial, 0.0)
        return nth_largest(gaussian_filter(d, SMOOTH_PX, mode="constant"), self.cfg.contact_min_pixels)

    def measure(self, frame: TactileFrame) -> tuple[float, np.ndarray]:
        """(deformation m, radial depth [H, W]) of one frame."""
        radial = self.radial_depth(frame)
        return self.deformation(radial), radial
