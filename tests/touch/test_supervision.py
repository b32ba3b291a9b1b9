"""From a touch measurement to training: the contact surface and its normals, the depth-only view, the
Gaussians at the contact (each against a brute-force or closed-form reference)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nbs_edge.config import SimTactileConfig, TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import axis_angle_to_matrix, make_pose, transform_points
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.sensors import SimTactileModel
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.project import quat_to_rotmat
from nbs_edge.touch.measure import measure_touch
from nbs_edge.touch.mesh import grid_mesh
from nbs_edge.touch.supervision import (
    ContactSeeds,
    contact_gaussians,
    contact_seeds,
    nearest_colors,
    touch_view,
    vertex_normals,
    z_to_normal_quats,
)
from tests.sims.conftest import plane_object, scene_of, sphere_object

R = 0.015
CFG = TouchConfig()


def measured(obj, T: np.ndarray):
    model = SimTactileModel(SimTactileConfig(gel_radius_m=R, image_size_px=96, elasticity_px=0.0))
    reading = model.sense(Renderer(scene_of(obj)), T)
    return measure_touch(reading.radial_depth, R, model.camera, T, CFG)


def test_vertex_normals_of_a_sphere_cap_point_out_of_the_sphere_towards_the_viewer():
    c, r = np.array([0.0, 0.0, 0.05]), 0.03
    th, ph = np.meshgrid(np.linspace(0, 0.6, 20), np.linspace(0, 2 * np.pi, 40), indexing="ij")
    dirs = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)], axis=-1)  # the near cap
    pts = c + r * dirs
    mesh = grid_mesh(pts, np.ones(th.shape, bool), 1.0)
    n = vertex_normals(mesh.vertices, mesh.faces, np.zeros(3))
    interior = np.isin(mesh.pixels.reshape(-1), np.arange(th.size).reshape(th.shape)[1:-1, 1:-1].ravel())
    exact = (mesh.vertices - c) / r
    assert np.degrees(np.arccos(np.clip(np.sum(n * exact, 1), -1, 1)))[interior].max() < 2.0
    assert np.allclose(np.linalg.norm(n[interior], axis=1), 1)


def test_seeds_of_a_pressed_plane_lie_on_it_with_its_normal_in_the_base_frame():
    R_tilt = axis_angle_to_matrix([0.3, -0.2, 0.1])
    T = make_pose(R_tilt, (0.4, 0.1, 0.2))
    # the plane 11 mm in front of the gel centre along the sensor axis, seen in the base frame
    d = 0.011
    plane_point = T[:3, 3] + d * R_tilt[:, 2]
    plane = plane_object(d)
    m = measured(dataclasses.replace(plane, vertices=transform_points(T, plane.vertices)), T)
    seeds = contact_seeds(m)
    assert len(seeds.points) > 100
    assert np.abs((seeds.points - plane_point) @ R_tilt[:, 2]).max() < 1e-6
    np.testing.assert_allclose(seeds.normals, np.tile(-R_tilt[:, 2], (len(seeds.normals), 1)), atol=1e-4)  # float32 depth


def test_touch_view_carries_the_measurement_and_a_weight_peaked_at_the_contact():
    m = measured(plane_object(0.011), np.eye(4))
    v = touch_view(m, "touch-003", 8.0)
    assert v.depth_only and v.name == "touch-003" and v.camera == m.camera
    np.testing.assert_array_equal(v.depth.numpy(), m.depth)
    np.testing.assert_array_equal(v.valid_mask.numpy(), m.valid)
    np.testing.assert_array_equal(v.T_world_camera, m.T_base_camera)
    cu, cv = m.contact_centre_px()
    w = v.depth_weight.numpy()
    vv, uu = np.unravel_index(np.argmax(w), w.shape)
    assert abs(uu + 0.5 - cu) <= 0.5 and abs(vv + 0.5 - cv) <= 0.5
    far = measured(plane_object(0.5), np.eye(4))
    with pytest.raises(DataError, match="no contact"):
        touch_view(far, "touch-004", 8.0)


def small_model() -> Gaussians:
    g = torch.Generator().manual_seed(3)
    means = torch.rand(50, 3, generator=g) * 0.05
    return Gaussians.create(means, torch.full((50, 3), 0.002), None, 0.5, torch.rand(50, 3, generator=g),
                            torch.zeros(50, 1), sh_degree=1)


def test_contact_gaussians_against_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.01, (400, 3))
    pts[:, 2] = 0.02
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    normals[:200] = [0.0, 0.6, 0.8]
    model = small_model()
    g = contact_gaussians(ContactSeeds(pts, normals), model, CFG)
    # one per occupied 1 mm voxel, the first point of each
    keys = np.floor(pts / CFG.gaussian_spacing_m).astype(int)
    first = sorted({tuple(k): i for i, k in reversed(list(enumerate(keys)))}.values())
    np.testing.assert_allclose(g.means.numpy(), pts[first], atol=1e-7)
    sub = pts[first]
    dist = np.linalg.norm(sub[:, None] - sub[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    knn = np.sort(dist, axis=1)[:, : CFG.gaussian_knn].mean(axis=1)
    np.testing.assert_allclose(g.scales[:, 0].numpy(), knn, rtol=1e-5)
    np.testing.assert_allclose(g.scales[:, 2].numpy(), CFG.gaussian_flatness * knn, rtol=1e-5)
    axes = quat_to_rotmat(g.quats.double()).numpy()[:, :, 2]
    np.testing.assert_allclose(axes, normals[first], atol=1e-6)
    means = model.means.detach().numpy()
    rgb = (model.params["sh0"].detach()[:, 0] * 0.28209479177387814 + 0.5).clamp(0, 1).numpy()
    nearest = np.argmin(np.linalg.norm(sub[:, None] - means[None], axis=2), axis=1)
    np.testing.assert_allclose(g.colors.numpy(), rgb[nearest], atol=1e-6)
    assert torch.all(g.extras[:, 0] == CFG.gaussian_object_logit) and g.extras.shape[1] == model.num_extras
    assert torch.allclose(g.opacities, torch.tensor(CFG.gaussian_opacity))
    n = model.append(g.means, g.scales, g.quats, g.opacities, g.colors, g.extras)  # accepted as they are
    assert n == len(g)


def test_contact_gaussians_need_the_object_channel_and_handle_an_empty_model():
    seeds = ContactSeeds(np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)))
    with pytest.raises(DataError, match="object"):
        contact_gaussians(seeds, Gaussians.empty(0, extra_channels=0), CFG)
    np.testing.assert_array_equal(nearest_colors(Gaussians.empty(0), np.zeros((2, 3))), np.full((2, 3), 0.5))


def test_quaternions_turn_z_onto_the_normals():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n[0], n[1], n[2] = [0, 0, 1], [0, 0, -1], [1e-12, 0, -1]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = quat_to_rotmat(torch.tensor(z_to_normal_quats(n))).numpy()
    np.testing.assert_allclose(R[:, :, 2], n, atol=1e-9)


def test_seeds_of_a_pressed_sphere_have_its_normals():
    centre, radius = np.array([0.0, 0.0, 0.042]), 0.03
    m = measured(sphere_object(tuple(centre), radius, subdivisions=7), np.eye(4))
    seeds = contact_seeds(m)
    exact = (seeds.points - centre) / np.linalg.norm(seeds.points - centre, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(seeds.normals * exact, 1), -1, 1)))
    assert np.median(angle) < 2.0
