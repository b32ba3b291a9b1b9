"""The helpers of bench.touch: area-uniform mesh sampling."""

from __future__ import annotations

import numpy as np

from bench.touch import sample_mesh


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
