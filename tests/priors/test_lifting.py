"""Lifting aligned depth to initial Gaussians: on the surface, deduplicated, kNN scales, attributes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from priors_fixtures import SPHERE_CENTER, SPHERE_RADIUS, scene_camera, sphere_view

from nbs_edge.config import LiftingConfig
from nbs_edge.errors import DataError
from nbs_edge.priors.lifting import knn_scale, lift_views, voxel_dedup


def views(n=3):
    cam = scene_camera()
    out = [sphere_view(cam, az, view_id=i) for i, az in enumerate(np.linspace(0, 240, n))]
    return [v for v, _ in out], [r for _, r in out]


def test_points_lie_on_the_true_surfaces_and_object_flags_are_right():
    vs, rs = views()
    cfg = LiftingConfig(fraction=0.05, upsample=2, dedup_voxel_m=0.0)
    g = lift_views(vs, [v.depth for v in vs], cfg, [r["object"] for r in rs], seed=1)
    assert len(g) > 100
    dist_sphere = np.abs(np.linalg.norm(g.means - SPHERE_CENTER, axis=1) - SPHERE_RADIUS)
    on_table = np.abs(g.means[:, 2]) < 3e-3
    # nearest upsampling: a sub-pixel keeps its pixel's depth, a few mm off on slanted surfaces
    assert np.all(on_table | (dist_sphere < 3e-3))
    assert g.is_object.any() and np.mean(dist_sphere[g.is_object] < 3e-3) > 0.97
    assert set(np.unique(g.view_index)) == {0, 1, 2}
    # fraction of the 2x-upsampled valid pixels, per view
    n_valid = sum(int((v.depth > 0).sum()) * 4 for v in vs)
    assert abs(len(g) - 0.05 * n_valid) <= 3


def test_attributes_shapes_and_activated_values():
    vs, _ = views(2)
    g = lift_views(vs, [v.depth for v in vs], LiftingConfig(fraction=0.02, colors="sampled"), seed=0)
    n = len(g)
    assert g.means.shape == (n, 3) and g.scales.shape == (n, 3) and g.quats.shape == (n, 4)
    np.testing.assert_allclose(np.linalg.norm(g.quats, axis=1), 1.0, atol=1e-6)
    assert np.all(g.opacities == np.float32(0.1))
    assert np.all(g.scales[:, 0] == g.scales[:, 1]) and np.all(g.scales > 0)
    assert g.colors.min() >= 0 and g.colors.max() <= 1
    # sampled colours are the image colours: the table is flat blue
    table = np.abs(g.means[:, 2]) < 3e-3
    np.testing.assert_allclose(g.colors[table].mean(axis=0), np.array([60, 120, 200]) / 255, atol=0.02)
    t = g.as_tensors()
    assert t["means"].dtype == torch.float32 and t["is_object"].dtype == torch.bool
    gr = lift_views(vs, [v.depth for v in vs], LiftingConfig(fraction=0.02, colors="random"), seed=0)
    assert np.abs(gr.colors.mean(axis=0) - 0.5).max() < 0.1  # uniform random colours


def test_knn_scale_against_brute_force():
    rng = np.random.default_rng(0)
    p = rng.random((200, 3))
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d[np.arange(200), np.arange(200)] = np.inf
    ref = np.sort(d, axis=1)[:, :3].mean(axis=1)
    np.testing.assert_allclose(knn_scale(p, 3), ref, rtol=1e-10)
    assert knn_scale(p[:1], 3)[0] > 0 and len(knn_scale(p[:0], 3)) == 0


def test_dedup_keeps_one_point_per_voxel_across_views():
    vs, _ = views(1)
    depth = vs[0].depth
    cfg = LiftingConfig(fraction=0.5, upsample=1, dedup_voxel_m=0.0)
    once = lift_views(vs, [depth], cfg, seed=0)
    twice = lift_views(vs * 2, [depth, depth], LiftingConfig(fraction=0.5, upsample=1, dedup_voxel_m=0.005), seed=0)
    keys = np.floor(twice.means.astype(np.float64) / 0.005).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(twice)  # no voxel twice
    assert len(twice) < 2 * len(once)
    pts = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.01, 0, 0]])
    assert voxel_dedup(pts, 0.005).tolist() == [0, 2]


def test_mismatched_inputs_are_data_errors():
    vs, _ = views(2)
    with pytest.raises(DataError, match="2 views but 1 depth"):
        lift_views(vs, [vs[0].depth])
    with pytest.raises(DataError, match="aligned depth"):
        lift_views(vs[:1], [np.zeros((3, 3), np.float32)])
