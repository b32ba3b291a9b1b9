"""Tactile gel depth along fisheye rays, and the reported-pose error."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import SimSensorConfig, SimTactileConfig
from nbs_edge.geometry import matrix_to_axis_angle
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.sensors import PoseNoise, SimTactileModel
from tests.sims.conftest import plane_object, scene_of, sphere_object

R = 0.015


def _model(**kw) -> SimTactileModel:
    return SimTactileModel(SimTactileConfig(gel_radius_m=R, image_size_px=64, elasticity_px=0.0, **kw))


def test_free_gel_has_its_radius_on_every_ray():
    model = _model()
    reading = model.sense(Renderer(scene_of(plane_object(1.0))), np.eye(4))
    on = reading.radial_depth > 0
    assert on.mean() > 0.7  # the image circle of a 180 degree fisheye
    assert np.allclose(reading.radial_depth[on], R, atol=1e-7)
    assert not reading.in_contact and len(reading.contact_points_base) == 0
    assert reading.image.shape == (64, 64, 3) and reading.image.dtype == np.uint8


def test_pressing_a_plane_gives_the_plane_distance_along_each_ray():
    d = 0.009  # plane 9 mm from the gel centre, perpendicular to its axis
    model = _model()
    reading = model.sense(Renderer(scene_of(plane_object(d))), np.eye(4))
    rays = model.camera.rays()
    on = reading.radial_depth > 0
    expected = np.minimum(R, d / np.maximum(rays[..., 2], 1e-9))
    expected = np.maximum(expected, (1 - model.cfg.max_compression) * R)
    assert np.allclose(reading.radial_depth[on], expected[on], atol=1e-6)
    assert reading.in_contact
    pts = reading.contact_points_base
    assert np.allclose(pts[:, 2], d, atol=1e-6)  # contact points lie on the plane
    free = model.sense(Renderer(scene_of(plane_object(1.0))), np.eye(4))
    assert np.abs(reading.image.astype(int) - free.image.astype(int)).mean() > 5  # the image shows it


def test_gel_inside_an_object_is_fully_pressed_not_nan():
    model = _model()
    reading = model.sense(Renderer(scene_of(sphere_object((0.0, 0.0, 0.0), 0.05, subdivisions=3))), np.eye(4))
    on = reading.radial_depth > 0
    assert np.all(np.isfinite(reading.radial_depth))
    assert np.allclose(reading.radial_depth[on], (1 - model.cfg.max_compression) * R, atol=1e-7)


def test_pose_noise_has_the_configured_spread():
    noise = PoseNoise(SimSensorConfig(pose_noise_trans_m=0.004, pose_noise_rot_deg=0.5))
    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.1, 0.4]
    errs = [np.linalg.inv(T) @ noise.perturb(T, rng) for _ in range(3000)]
    trans = np.array([E[:3, 3] for E in errs])
    rot = np.array([matrix_to_axis_angle(E[:3, :3]) for E in errs])
    assert trans.std(axis=0) == pytest.approx([0.004] * 3, rel=0.08)
    assert rot.std(axis=0) == pytest.approx([np.deg2rad(0.5)] * 3, rel=0.08)
    off = PoseNoise(SimSensorConfig(pose_noise_trans_m=0.0, pose_noise_rot_deg=0.0))
    assert np.allclose(off.perturb(T, rng), T)
