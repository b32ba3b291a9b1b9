"""Tactile points p = d t, the contact filter, and the pixel-grid mesh."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.touch.mesh import grid_mesh
from nbs_edge.touch.points import image_disc, nth_largest, tactile_points

CAM = FisheyeCamera(16, 16, 16 / np.pi, 16 / np.pi, 8.0, 8.0)  # equidistant, 180 deg across the image


def test_points_are_depth_times_unit_ray():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.01, 0.015, (16, 16)).astype(np.float32)
    pts = tactile_points(d, 0.015, CAM, contact_threshold=1e-3)
    for v, u in [(0, 0), (8, 8), (3, 12), (15, 2)]:
        ray = CAM.unproject_rays(np.array([u + 0.5, v + 0.5]))
        assert np.allclose(pts.points[v, u], d[v, u] * ray, atol=1e-9)
        assert np.isclose(np.linalg.norm(pts.points[v, u]), d[v, u], atol=1e-7)
    assert np.allclose(pts.deformation, 0.015 - d, atol=1e-7)
    np.testing.assert_array_equal(pts.contact, (0.015 - d > 1e-3) & image_disc(CAM, 1.0))  # corners: outside


def test_contact_needs_the_disc_the_threshold_and_a_reading():
    d = np.full((16, 16), 0.010, np.float32)  # 5 mm deformation everywhere
    d[0, :] = 0.0  # no reading
    ref = np.full((16, 16), 0.015, np.float32)
    ref[5, 5] = 0.0105  # only 0.5 mm there
    pts = tactile_points(d, ref, CAM, contact_threshold=1e-3, max_radius_frac=0.5)
    disc = image_disc(CAM, 0.5)
    assert disc.sum() < 0.25 * disc.size and disc[8, 8] and not disc[1, 1]
    expected = disc & (d > 0)
    expected[5, 5] = False
    np.testing.assert_array_equal(pts.contact, expected)
    assert pts.deformation[0, 3] == 0 and pts.contact_points.shape == (int(expected.sum()), 3)


@pytest.mark.parametrize("bad, needle", [(np.nan, "NaN"), (-0.001, "negative")])
def test_nan_or_negative_depth_is_a_data_error(bad, needle):
    d = np.full((16, 16), 0.01, np.float32)
    d[4, 4] = bad
    with pytest.raises(DataError, match=needle) as exc:
        tactile_points(d, 0.015, CAM, 1e-3, sensor="dt7")
    assert "dt7" in str(exc.value)
    with pytest.raises(DataError, match="expected 16x16"):
        tactile_points(np.zeros((8, 8), np.float32), 0.015, CAM, 1e-3)


def test_nth_largest():
    v = np.array([3.0, 9.0, 1.0, 7.0])
    assert nth_largest(v, 1) == 9.0 and nth_largest(v, 2) == 7.0 and nth_largest(v, 5) == 0.0


def test_grid_mesh_connectivity_and_long_edges():
    H, W = 4, 5
    x, y = np.meshgrid(np.arange(W) * 1e-3, np.arange(H) * 1e-3)
    pts = np.stack([x, y, np.full_like(x, 0.01)], -1)
    valid = np.ones((H, W), bool)
    mesh = grid_mesh(pts, valid, 2e-3)
    assert mesh.num_faces == 2 * (H - 1) * (W - 1) and len(mesh.vertices) == H * W
    # every face is a right triangle of grid neighbours with legs of 1 mm
    v = mesh.vertices[mesh.faces]
    edges = np.sort(np.linalg.norm(v - np.roll(v, 1, axis=1), axis=2), axis=1)
    assert np.allclose(edges, [1e-3, 1e-3, np.sqrt(2) * 1e-3])
    # the vertices remember their pixels
    np.testing.assert_allclose(mesh.vertices, pts.reshape(-1, 3)[mesh.pixels])
    # one invalid pixel in the middle removes the 6 triangles that use it
    valid[1, 2] = False
    assert grid_mesh(pts, valid, 2e-3).num_faces == 2 * (H - 1) * (W - 1) - 6
    # a pixel pushed 5 mm away: its triangles have long edges and go
    pts2 = pts.copy()
    pts2[2, 2, 2] += 5e-3
    m2 = grid_mesh(pts2, np.ones((H, W), bool), 2e-3)
    assert m2.num_faces == 2 * (H - 1) * (W - 1) - 6
    assert 2 * W + 2 not in set(m2.pixels.tolist())
