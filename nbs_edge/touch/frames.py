"""Checks on tactile frames before any depth is estimated from them."""

from __future__ import annotations

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import TactileFrame


def check_tactile_frame(frame: TactileFrame, expected: FisheyeCamera | None = None) -> FisheyeCamera:
    """The frame's calibrated fisheye; DataError naming the sensor and the expected shape when the frame
    has no calibration, its image does not match its calibration, or (``expected``) another sensor's."""
    sensor = frame.provenance.device_id
    want = expected if expected is not None else frame.camera
    shape = f"{want.height}x{want.width}" if want is not None else "HxW"
    if frame.camera is None:
        raise DataError(f"tactile '{sensor}': frame {frame.provenance.seq} has no calibration (fisheye model); "
                        f"expected a calibrated {shape} frame")
    h, w = frame.image.shape[:2]
    if (h, w) != (want.height, want.width):
        raise DataError(f"tactile '{sensor}': frame {frame.provenance.seq} is {h}x{w}, expected {shape} "
                        f"(calibration '{frame.calibration_id}')")
    if expected is not None and frame.camera != expected:
        raise DataError(f"tactile '{sensor}': frame {frame.provenance.seq} carries another calibration than "
                        f"the {shape} fisheye expected")
    return frame.camera


def check_radial_depth(depth: np.ndarray, camera: FisheyeCamera, sensor: str, what: str = "radial depth") -> np.ndarray:
    """``depth`` [H, W] float32 metres (0 = no reading); DataError on a wrong shape, NaN/inf or negative values."""
    d = np.asarray(depth)
    if d.shape != (camera.height, camera.width):
        raise DataError(f"tactile '{sensor}': {what} is {'x'.join(map(str, d.shape))}, expected "
                        f"{camera.height}x{camera.width}")
    if not np.all(np.isfinite(d)):
        raise DataError(f"tactile '{sensor}': {what} has {int((~np.isfinite(d)).sum())} NaN/inf pixels")
    if np.any(d < 0):
        raise DataError(f"tactile '{sensor}': {what} has {int((d < 0).sum())} negative pixels (min {float(d.min()):.4g} m)")
    return d.astype(np.float32, copy=False)
