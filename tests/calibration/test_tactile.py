"""DenseTact gel circle against the twin's true gel disc; the written file is what drivers/densetact.py reads."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.calibration import files, tactile
from nbs_edge.config import NbsConfig
from nbs_edge.drivers.densetact import DenseTactCalibration, crop_and_mask
from nbs_edge.errors import DataError
from nbs_edge.sims.world import SimWorld


def _frames(fov: float, size: int, n: int = 3):
    cfg = NbsConfig()
    cfg.sim.tactile.fov_deg, cfg.sim.tactile.image_size_px = fov, size
    world = SimWorld(cfg)
    return [world.touch().image for _ in range(n)], world.calibration_truth()["tactile"]


@pytest.mark.parametrize(("fov", "size"), [(200.0, 96), (190.0, 160), (180.0, 96)])
def test_gel_circle_within_2_px_of_the_truth(fov, size):
    frames, truth = _frames(fov, size)
    c = tactile.find_gel_circle(frames)
    assert np.hypot(c.center[0] - truth["center_px"][0], c.center[1] - truth["center_px"][1]) < 2.0
    assert abs(c.radius - truth["radius_px"]) < 2.0


def test_reference_is_the_median_and_a_shadow_in_one_frame_is_gone():
    frames, _ = _frames(200.0, 96)
    shadowed = frames[0].copy()
    shadowed[40:50, 40:50] = 0
    ref = tactile.reference_image([shadowed, frames[1], frames[2]])
    assert np.array_equal(ref, frames[1])  # the twin's no-contact frames are identical


def test_written_file_loads_in_the_driver_and_its_crop_and_mask_match(tmp_path):
    frames, truth = _frames(200.0, 160)
    circle = tactile.find_gel_circle(frames)
    crop = tactile.choose_crop(circle, (160, 160))
    fisheye = tactile.datasheet_fisheye(circle, (160, 160), 90.0)
    assert abs(fisheye.fx - truth["fisheye"]["fx"]) / truth["fisheye"]["fx"] < 0.03
    d = files.densetact_dict("dt-sim", (160, 160), circle.center, circle.radius, crop, 156, fisheye, "ref.png")
    path = files.atomic_write_json(tmp_path / "dt.json", d)
    cal = DenseTactCalibration.load(path)
    assert cal.center == pytest.approx(circle.center) and cal.radius == pytest.approx(circle.radius)
    assert cal.crop_size == crop and cal.fisheye.fx == pytest.approx(fisheye.fx)
    ref = tactile.crop_reference(circle, crop)
    bgr = np.ascontiguousarray(circle.reference[..., ::-1])
    assert np.array_equal(crop_and_mask(bgr, cal), ref)  # the driver's crop of the raw frame is the reference


def test_no_gel_and_a_crop_off_the_image_are_errors():
    with pytest.raises(DataError, match="no gel circle"):
        tactile.find_gel_circle([np.zeros((96, 96, 3), np.uint8)])
    frames, _ = _frames(200.0, 96)
    c = tactile.find_gel_circle(frames)
    with pytest.raises(DataError, match="leaves the"):
        tactile.choose_crop(c, (96, 96), crop_size=96 + 2)
