"""The contact monitor's deformation: robust to per-pixel depth noise, equal to a real press."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.touch.contact import ContactMeter

N = 96
CAM = FisheyeCamera(N, N, N / np.pi, N / np.pi, N / 2, N / 2)
R = 0.015


class TableDepth:
    """A depth 'model' that returns the array stored for each frame seq."""

    needs_reference = False

    def __init__(self) -> None:
        self.by_seq: dict[int, np.ndarray] = {}

    def frame(self, depth: np.ndarray, camera: FisheyeCamera | None = CAM, size: int = N) -> TactileFrame:
        seq = len(self.by_seq)
        self.by_seq[seq] = depth.astype(np.float32)
        return TactileFrame(np.zeros((size, size, 3), np.uint8), "c", Provenance.now("dt1", seq), camera)

    def predict(self, frame: TactileFrame, reference: TactileFrame | None = None) -> np.ndarray:
        return self.by_seq[frame.provenance.seq]


def test_noise_is_not_contact_and_a_press_is_measured():
    rng = np.random.default_rng(0)
    model = TableDepth()
    noise = 1e-4  # the twin's default network noise
    meter = ContactMeter(model, model.frame(R + rng.normal(0, noise, (N, N))), TouchConfig())
    free = [meter.measure(model.frame(R + rng.normal(0, noise, (N, N))))[0] for _ in range(30)]
    assert max(free) < 0.5 * TouchConfig().contact_threshold  # no false contact from noise
    pressed = R + rng.normal(0, noise, (N, N))
    pressed[40:48, 44:52] -= 0.002  # an 8x8 px patch pressed 2 mm
    d, radial = meter.measure(model.frame(pressed))
    assert d == pytest.approx(0.002, abs=3e-4) and radial.shape == (N, N)
    tiny = R + np.zeros((N, N))
    tiny[45, 45] -= 0.003  # one pixel: fewer than contact_min_pixels, not a contact
    assert meter.measure(model.frame(tiny))[0] < TouchConfig().contact_threshold


def test_frames_of_another_size_or_without_calibration_are_refused():
    model = TableDepth()
    meter = ContactMeter(model, model.frame(np.full((N, N), R)), TouchConfig())
    with pytest.raises(DataError, match=f"dt1.*expected {N}x{N}"):
        meter.measure(model.frame(np.full((64, 64), R), camera=FisheyeCamera(64, 64, 20, 20, 32, 32), size=64))
    with pytest.raises(DataError, match="no calibration"):
        meter.measure(model.frame(np.full((N, N), R), camera=None))
    bad = np.full((N, N), R)
    bad[3, 3] = np.nan
    with pytest.raises(DataError, match="NaN"):
        meter.measure(model.frame(bad))
