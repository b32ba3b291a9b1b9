"""splat.metrics.surface_error against brute-force pairwise distances (torch.cdist)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat.metrics import surface_error


def _sphere(n: int, r: float, seed: int) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return r * v / np.linalg.norm(v, axis=1, keepdims=True) + np.array([0.0, 0.0, r])


def test_both_directions_match_brute_force():
    surface = _sphere(2000, 0.05, 0)  # an object of radius 5 cm standing on z = 0
    rng = np.random.default_rng(1)
    means = np.concatenate([_sphere(500, 0.05, 2) + rng.normal(0, 0.002, (500, 3)),  # on the surface
                            rng.uniform(-0.06, 0.06, (40, 3)) + [0, 0, 0.05],  # floaters near it
                            rng.uniform(-0.3, 0.3, (60, 3)) * [1, 1, 0] + [0.2, 0.2, 0.0],  # the table
                            [[1.0, 1.0, 1.0]]])  # far away: outside the region
    opac = rng.uniform(0, 1, len(means))
    opac[-1] = 0.9
    e = surface_error(torch.tensor(means), torch.tensor(opac), surface, ground_z=0.0)
    m = torch.tensor(means[opac > 0.5])
    d = torch.cdist(torch.tensor(surface), m)
    assert e.to_model_m == pytest.approx(float(d.min(1).values.mean()), rel=1e-9)
    lo, hi = surface.min(0) - 0.02, surface.max(0) + 0.02
    keep = np.all((m.numpy() >= lo) & (m.numpy() <= hi), 1) & (m.numpy()[:, 2] > 0.005)
    want = float(d.min(0).values[torch.tensor(keep)].mean())
    assert e.to_surface_m == pytest.approx(want, rel=1e-9)
    assert e.gaussians == int(keep.sum())
    assert e.symmetric_m == pytest.approx((e.to_model_m + e.to_surface_m) / 2)
    assert 0.001 < e.to_model_m < 0.01


def test_empty_cases_and_bad_input():
    surface = _sphere(100, 0.05, 0)
    none = surface_error(np.zeros((3, 3)), np.full(3, 0.1), surface)  # nothing opaque
    assert math.isnan(none.to_model_m) and math.isnan(none.symmetric_m) and none.gaussians == 0
    far = surface_error(np.array([[2.0, 2.0, 2.0]]), np.array([0.9]), surface)  # opaque, but not near the object
    assert math.isnan(far.to_surface_m) and far.symmetric_m == far.to_model_m > 1.0
    with pytest.raises(DataError, match="opacities"):
        surface_error(np.zeros((3, 3)), np.ones(2), surface)
    with pytest.raises(DataError, match="no surface"):
        surface_error(np.zeros((3, 3)), np.ones(3), np.zeros((0, 3)))
