"""The z-buffer against depths worked out by hand and against trimesh's ray caster."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.touch.raster import rasterize_mesh

CAM = PinholeCamera(8, 6, 10.0, 10.0, 4.0, 3.0)


def test_one_triangle_by_hand():
    # a tilted triangle: vertices (camera frame) chosen so its plane is z = 1 + 0.5 x
    V = np.array([[-0.2, -0.2, 0.9], [0.3, -0.2, 1.15], [-0.2, 0.25, 0.9]])
    depth, valid = rasterize_mesh(V, np.array([[0, 1, 2]]), CAM)
    # projected vertices (1.778, 0.778), (6.609, 1.261), (1.778, 5.778)
    # pixel (u=3, v=2): centre (3.5, 2.5) inside; ray (-0.05, -0.05, 1); z = 1 + 0.5 x, x = -0.05 z -> z = 1 / 1.025
    assert valid[2, 3] and depth[2, 3] == pytest.approx(1 / 1.025, rel=1e-6)
    # pixel (u=2, v=2): ray (-0.15, -0.05, 1) -> z = 1 / 1.075
    assert valid[2, 2] and depth[2, 2] == pytest.approx(1 / 1.075, rel=1e-6)
    # pixel (u=4, v=3): centre (4.5, 3.5) lies just beyond the hypotenuse (v = 3.23 there) -> empty
    assert not valid[3, 4] and depth[3, 4] == 0
    # brute force over every pixel centre: point-in-triangle with barycentrics in 3D along the ray
    for v in range(CAM.height):
        for u in range(CAM.width):
            r = np.array([(u + 0.5 - CAM.cx) / CAM.fx, (v + 0.5 - CAM.cy) / CAM.fy, 1.0])
            z = 1.0 / (1.0 - 0.5 * r[0])
            p = r * z
            e1, e2 = V[1] - V[0], V[2] - V[0]
            a, b = np.linalg.lstsq(np.stack([e1, e2], 1), p - V[0], rcond=None)[0]
            inside = a >= -1e-9 and b >= -1e-9 and a + b <= 1 + 1e-9
            assert valid[v, u] == inside, (u, v)
            if inside:
                assert depth[v, u] == pytest.approx(z, rel=1e-6)


def test_nearest_triangle_wins_and_behind_camera_is_skipped():
    big = np.array([[-5, -5, 2.0], [5, -5, 2.0], [0, 5, 2.0]])
    near = big * [1, 1, 0.5]  # same triangle at z = 1
    behind = big * [1, 1, -1]
    V = np.concatenate([big, near, behind])
    F = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    depth, valid = rasterize_mesh(V, F, CAM)
    assert valid.all() and np.allclose(depth, 1.0)
    depth2, _ = rasterize_mesh(V, F[[0, 2]], CAM)
    assert np.allclose(depth2, 2.0)


def test_against_trimesh_ray_casting_on_a_bumpy_surface():
    trimesh = pytest.importorskip("trimesh")
    rng = np.random.default_rng(3)
    n = 30
    x, y = np.meshgrid(np.linspace(-0.02, 0.02, n), np.linspace(-0.02, 0.02, n))
    z = 0.05 + 0.004 * np.sin(180 * x) * np.cos(140 * y) + 0.0005 * rng.standard_normal(x.shape)
    V = np.stack([x, y, z], -1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    cam = PinholeCamera.from_fov(48, 48, 50.0)
    depth, valid = rasterize_mesh(V, F, cam)
    rays = cam.unproject(cam.pixel_grid(), np.ones((48, 48))).reshape(-1, 3)
    mesh = trimesh.Trimesh(V, F, process=False)
    tri = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)  # pure numpy, independent of this module
    loc, ray_idx, _ = tri.intersects_location(np.zeros_like(rays), rays, multiple_hits=False)
    ref = np.zeros(48 * 48)
    ref[ray_idx] = loc[:, 2]
    ref = ref.reshape(48, 48)
    hit = ref > 0
    interior = hit & valid
    assert interior.sum() > 0.5 * hit.size
    assert np.abs(depth[interior] - ref[interior]).max() < 1e-8  # float32 output
    assert (hit != valid).sum() <= 2  # pixel centres exactly on the outer boundary may differ


def test_bad_inputs_are_typed_errors():
    with pytest.raises(DataError, match="undistorted"):
        rasterize_mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), PinholeCamera(8, 6, 10, 10, 4, 3, (0.1, 0, 0, 0)))
    with pytest.raises(DataError, match="face indices"):
        rasterize_mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]), CAM)
    depth, valid = rasterize_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), CAM)
    assert not valid.any() and depth.shape == (6, 8)
