"""The helpers of bench.touch: disc orientation and area-uniform mesh sampling."""

from __future__ import annotations

import numpy as np
import torch

from bench.touch import sample_mesh, z_to_normal_quats
from nbs_edge.splat.project import quat_to_rotmat


def test_quaternions_turn_z_onto_the_normals():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n[0], n[1], n[2] = [0, 0, 1], [0, 0, -1], [1e-12, 0, -1]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = quat_to_rotmat(torch.tensor(z_to_normal_quats(n))).numpy()
    np.testing.assert_allclose(R[:, :, 2], n, atol=1e-9)


def test_mesh_samples_lie_on_the_faces_with_their_normals():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2.0]])
    f = np.array([[0, 1, 2], [0, 1, 3]])  # areas 0.5 (z = 0 plane) and 1.0 (y = 0 plane)
    pts, nrm, area = sample_mesh(v, f, 3000, np.random.default_rng(1))
    assert np.isclose(area, 1.5)
    on_z = np.isclose(pts[:, 2], 0) & (pts[:, 0] + pts[:, 1] <= 1 + 1e-12)
    on_y = np.isclose(pts[:, 1], 0) & (pts[:, 0] + pts[:, 2] / 2 <= 1 + 1e-12)
    assert np.all(on_z | on_y)
    assert abs(on_y.mean() - 2 / 3) < 0.03  # proportional to area
    assert np.allclose(np.abs(nrm[on_z & ~on_y, 2]), 1) and np.allclose(np.abs(nrm[on_y & ~on_z, 1]), 1)
