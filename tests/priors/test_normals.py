"""Normals from depth against closed forms (tilted plane, sphere)."""

from __future__ import annotations

import numpy as np
from priors_fixtures import SPHERE_CENTER, render_sphere_on_table, scene_camera, sphere_view

from nbs_edge.geometry import PinholeCamera, inverse, transform_points
from nbs_edge.priors.normals import normals_from_depth


def plane_depth(cam: PinholeCamera, n: np.ndarray, d0: float) -> np.ndarray:
    """z-depth of the plane n . p = d0 (camera frame) along every pixel ray."""
    rays = cam.unproject(cam.pixel_grid(), np.ones((cam.height, cam.width)))
    return (d0 / (rays @ n)).astype(np.float32)


def test_tilted_plane_has_its_analytic_normal_facing_the_camera():
    cam = PinholeCamera.from_fov(64, 48, 70)
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    depth = plane_depth(cam, n, -0.8)  # n . p = -0.8: plane in front, n towards the camera
    normals, valid = normals_from_depth(depth, cam)
    assert valid.all()
    np.testing.assert_allclose(normals.reshape(-1, 3), np.broadcast_to(n, (64 * 48, 3)), atol=1e-4)


def test_sphere_normals_match_the_radial_direction():
    cam = scene_camera()
    v, r = sphere_view(cam, 30)
    normals, valid = normals_from_depth(v.depth, cam)
    pts = cam.backproject_depth(v.depth)
    center_cam = transform_points(inverse(v.T_world_camera), SPHERE_CENTER)
    radial = pts - center_cam
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
    inner = r["object"] & valid
    cos = np.sum(normals[inner] * radial[inner], axis=-1)
    assert inner.sum() > 200 and np.median(cos) > 0.995 and np.percentile(cos, 5) > 0.95


def test_holes_and_silhouettes_are_invalid():
    cam = scene_camera()
    rr = render_sphere_on_table(cam, sphere_view(cam, 0)[0].T_world_camera)
    depth = rr["depth"].copy()
    depth[10:14, 10:14] = 0
    normals, valid = normals_from_depth(depth, cam)
    assert not valid[10:14, 10:14].any() and np.all(normals[10:14, 10:14] == 0)
    # a pixel surrounded by holes has no tangent
    isolated = np.zeros_like(depth)
    isolated[5, 5] = 1.0
    assert not normals_from_depth(isolated, cam)[1].any()
    # at the sphere's occluding contour against the far table, neighbours across the jump are not used
    n_all = np.linalg.norm(normals[valid], axis=-1)
    np.testing.assert_allclose(n_all, 1.0, atol=1e-5)
