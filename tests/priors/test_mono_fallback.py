"""Model-free monocular depth: sensor depth hole-filled and edge-preserving smoothed."""

from __future__ import annotations

import numpy as np
import pytest
from priors_fixtures import scene_camera, sphere_view

from nbs_edge.config import MonoDepthConfig
from nbs_edge.errors import ConfigError
from nbs_edge.priors.mono_depth import FallbackMonoDepth, MonoDepth, fill_holes_nearest, make_mono_depth
from nbs_edge.priors.views import PriorView


def test_holes_are_filled_from_the_nearest_valid_pixel():
    d = np.array([[1.0, 0.0, 0.0, 2.0]], np.float32)
    np.testing.assert_array_equal(fill_holes_nearest(d), [[1.0, 1.0, 2.0, 2.0]])
    assert not fill_holes_nearest(np.zeros((3, 3), np.float32)).any()


def test_noise_is_smoothed_but_the_object_edge_is_kept():
    cam = scene_camera()
    v, r = sphere_view(cam, 0)
    rng = np.random.default_rng(0)
    noisy = v.depth + rng.normal(0, 0.002, v.depth.shape).astype(np.float32)
    holes = rng.random(v.depth.shape) < 0.1
    noisy[holes] = 0
    view = PriorView(v.rgb, noisy, cam, v.T_world_camera)
    mono = FallbackMonoDepth()
    assert isinstance(mono, MonoDepth) and mono.output_kind == "metric"
    out = mono.predict(view)
    assert out.shape == v.depth.shape and np.all(out > 0)
    interior = ~(r["object"] ^ np.roll(r["object"], 2, 0)) & ~(r["object"] ^ np.roll(r["object"], 2, 1))
    err_in = np.abs(out - v.depth)[interior]
    assert np.median(err_in) < np.median(np.abs(noisy - v.depth)[interior & ~holes])  # smoothed
    # edge-preserving: far from a box blur across the sphere's contour
    assert np.percentile(np.abs(out - v.depth)[r["object"]], 95) < 0.01


def test_factory_builds_fallback_and_requires_a_twin_for_sim():
    assert isinstance(make_mono_depth(MonoDepthConfig(type="fallback")), FallbackMonoDepth)
    assert isinstance(make_mono_depth(MonoDepthConfig(type="auto")), FallbackMonoDepth)
    with pytest.raises(ConfigError, match="only a twin rig simulates monocular depth"):
        make_mono_depth(MonoDepthConfig(type="sim"))
