"""Ground truth is exact: analytic plane and sphere depths, silhouettes, and a brute-force ray reference."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.sims.renderer import Renderer, _TrimeshBackend
from tests.sims.conftest import plane_object, scene_of, sphere_object

CAM = PinholeCamera.from_fov(64, 48, 60.0)
IDENTITY = np.eye(4)  # camera at the origin looking along +z


def ray_sphere(dirs: np.ndarray, origin: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    """Closed-form nearest positive hit distance along unit rays (inf on a miss)."""
    oc = origin - c
    b = dirs @ oc
    disc = b * b - (oc @ oc - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where(disc >= 0, t, np.inf)


def moller_trumbore(o: np.ndarray, d: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Brute-force nearest hit distance of each ray (N, 3) against every triangle (F, 3, 3), float64."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.full(len(d), np.inf)
    for i in range(len(d)):
        p = np.cross(d[i], e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o[i] - tri[:, 0]
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d[i]) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if hit.any():
            out[i] = t[hit].min()
    return out


def test_plane_depth_is_its_distance_everywhere():
    for z in (0.37, 1.25):
        res = Renderer(scene_of(plane_object(z))).render(CAM, IDENTITY)
        assert np.all(res.instances == 1)
        assert np.max(np.abs(res.depth - z)) < 1e-4
        rays = CAM.rays()
        assert np.allclose(res.ray_range, z / rays[..., 2], atol=1e-4)  # range = z / cos
        assert np.allclose(res.cos_incidence, rays[..., 2], atol=1e-5)


def test_tilted_camera_sees_the_plane_at_the_right_depth():
    # camera 0.8 m above the plane z = 0, looking straight down: every pixel's z-depth is 0.8
    T = look_at([0.1, 0.2, 0.8], [0.1, 0.2, 0.0], up=(0.0, 1.0, 0.0))
    res = Renderer(scene_of(plane_object(0.0))).render(CAM, T)
    assert np.max(np.abs(res.depth - 0.8)) < 1e-4


def test_sphere_depth_matches_closed_form_and_brute_force():
    c, r = np.array([0.02, -0.01, 0.6]), 0.1
    sphere = sphere_object(tuple(c), r, subdivisions=6)
    renderer = Renderer(scene_of(sphere))
    res = renderer.render(CAM, IDENTITY)
    rays = CAM.rays().reshape(-1, 3)
    t_exact = ray_sphere(rays, np.zeros(3), c, r).reshape(CAM.height, CAM.width)
    inside = np.isfinite(t_exact)
    # away from the limb, the tessellated sphere is within its chord error of the true sphere
    z_exact = (t_exact * CAM.rays()[..., 2])
    core = inside & (res.cos_incidence > 0.5)
    assert core.sum() > 100
    assert np.max(np.abs(res.depth[core] - z_exact[core])) < 1e-4
    # and equals an independent float64 ray/triangle intersection of the same mesh
    pick = np.flatnonzero(res.hit.reshape(-1))[::7][:40]
    tri = sphere.vertices[sphere.faces]
    t_ref = moller_trumbore(np.zeros((len(pick), 3)), rays[pick], tri)
    assert np.allclose(res.ray_range.reshape(-1)[pick], t_ref, atol=1e-5)


def test_instance_id_at_a_known_silhouette():
    c, r = np.array([0.0, 0.0, 1.0]), 0.2
    cam = PinholeCamera(101, 101, 100.0, 100.0, 50.5, 50.5)
    res = Renderer(scene_of(plane_object(3.0, instance_id=1), sphere_object(tuple(c), r, subdivisions=6))).render(
        cam, IDENTITY)
    # the silhouette's angular radius is asin(r / d); in pixels from the centre: f * tan(asin(0.2))
    rad_px = 100.0 * np.tan(np.arcsin(r / 1.0))
    row = 50
    cols = np.arange(101)
    dist = np.abs(cols + 0.5 - 50.5)
    assert np.all(res.instances[row, dist < rad_px - 0.6] == 10)
    assert np.all(res.instances[row, dist > rad_px + 0.6] == 1)
    assert res.object_mask[row, 50] and not res.object_mask[row, 0]
    assert res.depth[row, 50] == pytest.approx(0.8, abs=1e-4)
    assert res.depth[row, 0] == pytest.approx(3.0, abs=1e-4)


def test_fallback_backend_agrees_with_embree():
    scene = scene_of(plane_object(2.0), sphere_object((0.0, 0.05, 1.0), 0.15, subdivisions=3))
    r = Renderer(scene)
    rays = CAM.rays().reshape(-1, 3)[::5]
    o = np.zeros_like(rays)
    a = r.cast(o, rays)
    b = _TrimeshBackend(r._tri).cast(o, rays)
    assert np.array_equal(a.face, b.face)
    assert np.allclose(a.t, b.t, atol=1e-5)
    assert np.allclose(a.u, b.u, atol=1e-4) and np.allclose(a.v, b.v, atol=1e-4)


def test_bad_pose_is_a_data_error():
    r = Renderer(scene_of(plane_object(1.0)))
    with pytest.raises(DataError, match="T_world_camera"):
        r.render(CAM, np.full((4, 4), np.nan))
    with pytest.raises(DataError, match="rigid"):
        r.render(CAM, np.diag([2.0, 1.0, 1.0, 1.0]))


def test_hits_project_back_to_their_pixel_centres_with_distortion():
    cam = PinholeCamera(48, 36, 40.0, 41.0, 24.3, 17.8, (-0.12, 0.03, 0.001, -0.002))
    T = look_at([0.3, -0.2, 0.9], [0.0, 0.0, 0.0], up=(0.0, 0.0, 1.0))
    res = Renderer(scene_of(plane_object(0.0), sphere_object((0.0, 0.0, 0.1), 0.1, subdivisions=3))).render(cam, T)
    pts_cam = cam.backproject_depth(res.depth)  # z-depth convention: unproject(uv, z)
    uv, ok = cam.project(pts_cam[res.hit])
    assert ok.all()
    assert np.allclose(uv, cam.pixel_grid()[res.hit], atol=1e-4)
    # and the points lie on the surfaces: the plane pixels at world z = 0
    from nbs_edge.geometry import transform_points

    world = transform_points(T, pts_cam[res.instances == 1])
    assert np.max(np.abs(world[:, 2])) < 1e-4
