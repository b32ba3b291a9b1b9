"""From the sim gel's radial depth to the touch-camera depth: a pressed plane and a pressed sphere."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import SimTactileConfig, TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import make_pose
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.sensors import SimTactileModel
from nbs_edge.touch.measure import measure_touch
from tests.sims.conftest import plane_object, scene_of, sphere_object

R = 0.015
CFG = TouchConfig()


def sensed(obj, T_base_sensor=None):
    model = SimTactileModel(SimTactileConfig(gel_radius_m=R, image_size_px=96, elasticity_px=0.0))
    T = np.eye(4) if T_base_sensor is None else T_base_sensor
    return model, model.sense(Renderer(scene_of(obj)), T)


@pytest.mark.parametrize("d", [0.0125, 0.010])
def test_flat_plane_pressed_at_a_known_depth_gives_a_constant_depth_image(d):
    model, reading = sensed(plane_object(d))
    m = measure_touch(reading.radial_depth, R, model.camera, np.eye(4), CFG)
    assert m.in_contact
    np.testing.assert_allclose(m.depth[m.valid], CFG.camera_offset_m + d, atol=1e-6)
    assert np.all(m.depth[~m.valid] == 0)
    # the valid region is the contact disc: theta up to min(acos(d / (R - threshold)), 0.85 * 90 deg)
    theta = min(np.arccos(d / (R - CFG.contact_threshold)), np.deg2rad(0.85 * 90))
    rho = d * np.tan(theta)  # contact radius on the plane
    cam = m.camera
    rays = cam.unproject(cam.pixel_grid(), np.ones((cam.height, cam.width)))
    lateral = (CFG.camera_offset_m + d) * np.hypot(rays[..., 0], rays[..., 1])
    spacing = 1.2e-3  # tactile pixel footprint on the plane near the disc edge
    assert m.valid[lateral < rho - spacing].all()
    assert not m.valid[lateral > rho + spacing].any()
    assert np.allclose(m.contact_points_base[:, 2], d, atol=1e-6)


def test_pressed_sphere_matches_the_sphere_seen_by_the_touch_camera():
    centre, radius = np.array([0.004, -0.002, 0.012 + 0.03]), 0.03  # sphere surface 12 mm from the gel centre
    T = make_pose(np.eye(3), (0.01, 0.02, 0.03))  # sensor not at the origin: the base frame matters
    model, reading = sensed(sphere_object(tuple(centre + T[:3, 3]), radius, subdivisions=7), T)
    m = measure_touch(reading.radial_depth, R, model.camera, T, CFG)
    assert m.valid.sum() > 50
    np.testing.assert_allclose(m.T_base_camera[:3, 3], T[:3, 3] - [0, 0, CFG.camera_offset_m])
    # analytic depth: first intersection of each pixel ray with the sphere (camera frame = sensor axes)
    cam = m.camera
    r = cam.unproject(cam.pixel_grid(), np.ones((cam.height, cam.width)))  # z = 1 rays
    c = centre + [0, 0, CFG.camera_offset_m]  # sphere centre in the camera frame
    a = np.sum(r * r, -1)
    b = -2 * np.sum(r * c, -1)
    disc = b * b - 4 * a * (c @ c - radius**2)
    z = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    # chord error of the sphere mesh and of the tactile mesh: well under 0.1 mm
    assert np.abs(m.depth[m.valid] - z[m.valid]).max() < 1e-4


def test_no_contact_gives_an_empty_touch():
    model, reading = sensed(plane_object(0.5))
    m = measure_touch(reading.radial_depth, R, model.camera, np.eye(4), CFG)
    assert not m.in_contact and m.mesh.num_faces == 0 and m.contact_centre_px() is None
    assert m.depth.shape == (CFG.camera_size_px, CFG.camera_size_px)


def test_bad_depth_and_pose_are_data_errors():
    model, reading = sensed(plane_object(0.01))
    d = reading.radial_depth.copy()
    d[40, 40] = np.nan
    with pytest.raises(DataError, match="NaN"):
        measure_touch(d, R, model.camera, np.eye(4), CFG, sensor="tactile0")
    with pytest.raises(DataError, match="T_base_sensor"):
        measure_touch(reading.radial_depth, R, model.camera, np.full((4, 4), np.nan), CFG)
