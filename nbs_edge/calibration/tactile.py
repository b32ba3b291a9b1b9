"""DenseTact gel geometry from no-contact frames: circle (``cv2.HoughCircles``), crop, mask, reference image.

1. The per-pixel median of the no-contact frames is the reference image (noise and the odd
   passing shadow removed).
2. ``cv2.HoughCircles`` (gradient method) finds the gel circle in it; the centre and radius are
   then refined by ``cv2.fitEllipse`` on the Canny edge pixels within a few pixels of that circle.
3. The crop is a square of ``crop_size`` around the centre; the mask keeps pixel centres within the
   radius (as ``drivers/densetact.py`` applies it).

Coordinates: the DenseTact file puts the origin at the image's top-left pixel *edge* (a pixel
centre at +0.5), so OpenCV's centres get +0.5 (the radius, a distance, is the same in both).

Fisheye model of the gel camera: solved from a fisheye board set (``cv2.fisheye.calibrate``,
``intrinsics.solve_intrinsics(model="fisheye")``) when there is one; otherwise the datasheet
model: equidistant (k = 0), principal point at the gel centre, and the gel rim at
``gel_edge_deg`` from the optical axis (f = radius / gel_edge in radians).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.calibration.cvmodel import HALF_PIXEL
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera

DEFAULT_CROP = 640
EDGE_BAND_PX = 3.0


@dataclass(frozen=True, eq=False)
class GelCircle:
    """The gel circle in the full image (pixel-edge origin) and the reference image it was found in."""

    center: tuple[float, float]
    radius: float
    reference: np.ndarray  # [H, W, 3] or [H, W] uint8, median of the no-contact frames
    frames: int
    hough_center: tuple[float, float]
    hough_radius: float


def reference_image(frames: list[np.ndarray]) -> np.ndarray:
    """Per-pixel median of frames of one size (uint8)."""
    if not frames:
        raise DataError("tactile: no frames")
    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise DataError(f"tactile: frames have different sizes {sorted(shapes)}")
    return np.median(np.stack(frames), axis=0).round().astype(np.uint8)


def find_gel_circle(frames: list[np.ndarray], radius_range: tuple[float, float] | None = None) -> GelCircle:
    """The gel circle of no-contact frames (see the module docstring); DataError when none is found.

    ``radius_range`` (px) bounds the search; default: 25 % to 60 % of the shorter image side.
    """
    import cv2

    ref = reference_image(frames)
    gray = cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY) if ref.ndim == 3 else ref
    h, w = gray.shape
    lo, hi = radius_range or (0.25 * min(h, w), 0.6 * min(h, w))
    blur = cv2.medianBlur(gray, 5)
    circles = cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT, dp=1, minDist=max(h, w), param1=100, param2=20,
                               minRadius=int(lo), maxRadius=int(np.ceil(hi)))
    if circles is None or len(circles[0]) == 0:
        raise DataError(f"tactile: no gel circle of radius {lo:.0f}..{hi:.0f} px in the {w}x{h} reference image "
                        f"(median of {len(frames)} frames); is the gel lit and in view?")
    cx, cy, r = (float(v) for v in circles[0][0])
    edges = cv2.Canny(blur, 50, 100)
    ys, xs = np.nonzero(edges)
    near = np.abs(np.hypot(xs - cx, ys - cy) - r) <= EDGE_BAND_PX
    ex, ey, er = cx, cy, r
    if near.sum() >= 20:
        pts = np.stack([xs[near], ys[near]], axis=1).astype(np.float32)
        (ex, ey), (a, b), _ = cv2.fitEllipse(pts)
        er = 0.25 * (a + b)  # mean semi-axis
        if abs(er - r) > 2 * EDGE_BAND_PX or np.hypot(ex - cx, ey - cy) > 2 * EDGE_BAND_PX:
            ex, ey, er = cx, cy, r  # the edge fit wandered off: keep Hough's circle
    return GelCircle((ex + HALF_PIXEL, ey + HALF_PIXEL), er, ref, len(frames),
                     (cx + HALF_PIXEL, cy + HALF_PIXEL), r)


def choose_crop(circle: GelCircle, image_size: tuple[int, int], crop_size: int | None = None) -> int:
    """The crop side: ``crop_size`` if given, else 640 when the gel fits, else the smallest even side holding
    the gel; DataError when that square around the centre leaves the image."""
    w, h = image_size
    if crop_size is None:
        need = int(np.ceil(2 * circle.radius))
        need += need % 2
        crop_size = DEFAULT_CROP if need <= DEFAULT_CROP <= min(w, h) else min(need, min(w, h))
    if crop_size < 2 * circle.radius - 1e-9:
        raise DataError(f"tactile: crop {crop_size} px cannot hold the gel circle of radius {circle.radius:.1f} px")
    half = crop_size / 2
    x0, y0 = int(round(circle.center[0] - half)), int(round(circle.center[1] - half))
    if x0 < 0 or y0 < 0 or x0 + crop_size > w or y0 + crop_size > h:
        raise DataError(f"tactile: a {crop_size} px crop around the gel centre ({circle.center[0]:.1f}, "
                        f"{circle.center[1]:.1f}) leaves the {w}x{h} image; centre the sensor's camera")
    return int(crop_size)


def datasheet_fisheye(circle: GelCircle, image_size: tuple[int, int], gel_edge_deg: float = 90.0) -> FisheyeCamera:
    """Equidistant fisheye centred on the gel with the gel rim at ``gel_edge_deg`` off axis."""
    if not 0 < gel_edge_deg < 180:
        raise DataError(f"--gel-edge-deg must be in (0, 180), got {gel_edge_deg}")
    f = circle.radius / np.radians(gel_edge_deg)
    return FisheyeCamera(image_size[0], image_size[1], f, f, circle.center[0], circle.center[1], (0.0, 0.0, 0.0, 0.0))


def crop_reference(circle: GelCircle, crop_size: int) -> np.ndarray:
    """The reference image cropped and masked as the DenseTact driver delivers frames (RGB [S, S, 3])."""
    half = crop_size / 2
    x0, y0 = int(round(circle.center[0] - half)), int(round(circle.center[1] - half))
    ref = circle.reference if circle.reference.ndim == 3 else np.repeat(circle.reference[..., None], 3, axis=2)
    crop = ref[y0:y0 + crop_size, x0:x0 + crop_size].copy()
    u = np.arange(crop_size) + 0.5
    du, dv = u[None, :] - (circle.center[0] - x0), u[:, None] - (circle.center[1] - y0)
    crop[du * du + dv * dv > circle.radius ** 2] = 0
    return crop


__all__ = ["DEFAULT_CROP", "GelCircle", "choose_crop", "crop_reference", "datasheet_fisheye", "find_gel_circle",
           "reference_image"]
