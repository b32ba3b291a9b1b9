"""The RGB-D sensor model v1 is measurable: quadratic noise law, holes, quantisation, mirror depth, colour
(v2, the stereo model: test_sensor_stereo.py)."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import SimSensorConfig
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.sensors import RgbdSensorModel
from tests.sims.conftest import plane_object, scene_of, sphere_object

CAM = PinholeCamera.from_fov(200, 150, 40.0)
EYE = np.eye(4)


def _noise_residuals(model: RgbdSensorModel, z: float, frames: int = 2) -> np.ndarray:
    gt = Renderer(scene_of(plane_object(z))).render(CAM, EYE)
    out = [model.measure_depth(gt, np.random.default_rng(k)).astype(np.float64) - gt.depth for k in range(frames)]
    return np.concatenate([o.ravel() for o in out])


@pytest.mark.parametrize("quant", [0.0, 0.001])
def test_depth_noise_std_follows_the_quadratic_law(quant):
    cfg = SimSensorConfig(model="v1", depth_noise_base_m=0.001, depth_noise_quadratic=0.004, depth_quantization_m=quant,
                          depth_edge_hole_m=0.0)
    model = RgbdSensorModel(cfg)
    stds = {}
    for z in (0.4, 1.2):
        res = _noise_residuals(model, z)
        expected = np.sqrt((0.001 + 0.004 * z * z) ** 2 + quant**2 / 12)  # + uniform rounding variance
        stds[z] = res.std()
        assert abs(res.mean()) < 4 * expected / np.sqrt(res.size)
        assert res.std() == pytest.approx(expected, rel=0.03)  # sampling error ~0.3 %
    # quadratic, not linear, growth: 0.00676 / 0.00164 ~ 4.1 (a linear law would give 3)
    assert stds[1.2] / stds[0.4] > 3.7


def test_depth_is_quantised_to_millimetres_and_zero_means_no_reading():
    model = RgbdSensorModel(SimSensorConfig(model="v1"))
    gt = Renderer(scene_of(plane_object(0.75))).render(CAM, EYE)
    d = model.measure_depth(gt, np.random.default_rng(0)).astype(np.float64)
    valid = d > 0
    assert valid.mean() > 0.99
    assert np.allclose(d[valid] * 1000, np.rint(d[valid] * 1000), atol=1e-3)


def test_holes_at_depth_edges_and_grazing_angles():
    model = RgbdSensorModel(SimSensorConfig(model="v1", depth_edge_hole_m=0.03, grazing_angle_deg=75.0))
    gt = Renderer(scene_of(plane_object(1.5, instance_id=1), sphere_object((0.0, 0.0, 0.8), 0.12))).render(CAM, EYE)
    d = model.measure_depth(gt, np.random.default_rng(1))
    sphere = gt.instances == 10
    edge = sphere & ~np.roll(sphere, 1, axis=1) | sphere & ~np.roll(sphere, -1, axis=1)
    assert np.all(d[edge] == 0)  # silhouette pixels (the depth jumps 0.7 m)
    interior = sphere & (gt.cos_incidence > 0.5)
    assert np.all(d[interior] > 0)
    graze = sphere & (gt.cos_incidence < np.cos(np.deg2rad(75.0)))
    assert graze.any() and np.all(d[graze] == 0)
    # a plane seen at 85 degrees incidence has no depth at all
    T = look_at([0.0, 0.0, 0.05], [0.0, 3.0, 0.0], up=(0.0, 0.0, -1.0))
    gt_plane = Renderer(scene_of(plane_object(0.0))).render(CAM, T)
    steep = gt_plane.hit & (gt_plane.cos_incidence < np.cos(np.deg2rad(75.0)))
    assert steep.any() and np.all(model.measure_depth(gt_plane, np.random.default_rng(0))[steep] == 0)


def test_mirror_like_object_reports_the_wrong_depth():
    scene = scene_of(plane_object(1.5, instance_id=1), sphere_object((0.0, 0.0, 0.8), 0.15, specular=True))
    gt = Renderer(scene).render(CAM, EYE)
    spec = gt.specular & (gt.cos_incidence > 0.7)
    assert spec.sum() > 50
    mirror = RgbdSensorModel(SimSensorConfig(model="v1", specular_depth="mirror"))
    d = mirror.measure_depth(gt, np.random.default_rng(0))
    seen = spec & (d > 0)
    # the reflected path goes back towards the camera and out of the scene, or beyond the surface
    assert np.all(d[seen] > gt.depth[seen] + 0.05)
    holes = RgbdSensorModel(SimSensorConfig(model="v1", specular_depth="hole")).measure_depth(gt, np.random.default_rng(0))
    assert np.all(holes[gt.specular] == 0)
    true = RgbdSensorModel(SimSensorConfig(model="v1", specular_depth="true", depth_noise_base_m=0.0,
                                           depth_noise_quadratic=0.0)).measure_depth(gt, np.random.default_rng(0))
    assert np.allclose(true[spec], gt.depth[spec], atol=6e-4)


def test_mirror_depth_is_the_virtual_image_of_a_flat_mirror():
    # a mirror plane at z = 0.5 facing the camera, a wall behind the camera at z = -0.3:
    # the mirror image of the wall lies at 0.5 + (0.5 + 0.3) = 1.3 m
    wall = plane_object(-0.3, instance_id=1)
    wall.faces = wall.faces[:, ::-1].copy()
    mirror = plane_object(0.5, half=0.2, instance_id=10)
    mirror.specular = True
    gt = Renderer(scene_of(wall, mirror)).render(PinholeCamera.from_fov(32, 24, 20.0), np.eye(4) @ _shift(0.0))
    assert np.allclose(gt.mirror_depth[gt.specular], 1.3, atol=1e-4)


def _shift(z: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = z
    return T


def test_colour_noise_and_exposure_changes():
    gt = Renderer(scene_of(plane_object(1.0))).render(CAM, EYE)
    noisy = RgbdSensorModel(SimSensorConfig(color_noise_std=3.0, exposure_jitter=0.0))
    c = noisy.measure_color(gt, np.random.default_rng(0)).astype(np.float64)
    resid = c - gt.color_f.astype(np.float64) * 255
    assert resid.std() == pytest.approx(np.sqrt(9.0 + 1 / 12), rel=0.05)
    exposure = RgbdSensorModel(SimSensorConfig(color_noise_std=0.0, exposure_jitter=0.05))
    means = [exposure.measure_color(gt, np.random.default_rng(k)).mean() for k in range(40)]
    rel = np.asarray(means) / (gt.color_f.mean() * 255)
    assert 0.03 < np.std(rel) < 0.08
