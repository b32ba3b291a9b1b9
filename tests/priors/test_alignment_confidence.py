"""The depth confidence map of the alignment (where a supported sensor reading agrees with the aligned depth)
against a per-pixel loop, and the per-mask switch."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import AlignmentConfig
from nbs_edge.priors.alignment import align_depth
from nbs_edge.priors.relabel import corroborated, sensor_noise_bound

H, W = 30, 40


def _scene(seed: int = 0):
    """Mono x, a noisy sensor y with holes, a lone flying pixel and a bump the mono misses; two masks and an object."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:H, 0:W]
    x = (0.5 + 0.3 * cols / W + 0.1 * rows / H).astype(np.float32)
    obj = np.zeros((H, W), bool)
    obj[8:20, 10:22] = True
    y = np.where(obj, 0.9 * x + 0.02, 1.1 * x - 0.05) + rng.normal(0, 0.0005, (H, W))
    y[rng.random((H, W)) < 0.05] = 0.0  # holes
    y[3, 30] = 2.5  # a flying pixel: no neighbour supports it
    y[24:27, 5:8] += 0.08  # a corroborated bump no fit explains: kept, so confident
    masks = np.zeros((1, H, W), bool)
    masks[0, :, W // 2:] = True
    return x, y.astype(np.float32), masks, obj


def _loop(depth, sensor, bound, frozen):
    out = np.zeros((H, W), bool)
    for i in range(H):
        for j in range(W):
            z = sensor[i, j]
            if z <= 0 or depth[i, j] <= 0 or frozen[i, j] or abs(depth[i, j] - z) > bound[i, j]:
                continue
            nbrs = [sensor[a, b] for a in range(i - 1, i + 2) for b in range(j - 1, j + 2)
                    if (a, b) != (i, j) and 0 <= a < H and 0 <= b < W]
            out[i, j] = any(n > 0 and abs(n - z) <= 2 * bound[i, j] for n in nbrs)
    return out


@pytest.mark.parametrize("specular", [False, True])
def test_confidence_matches_a_per_pixel_loop(specular):
    x, y, masks, obj = _scene()
    cfg = AlignmentConfig(specular_object=specular)
    r = align_depth(x, y, masks, object_mask=obj, cfg=cfg)
    bound = sensor_noise_bound(y, cfg.confidence_sigmas, 0.002, 0.004)  # align_depth's default sensor_noise
    want = _loop(r.depth, y, bound, obj if specular else np.zeros((H, W), bool))
    assert np.array_equal(r.confidence, want)
    assert r.report.confident == int(want.sum())
    assert not r.confidence[y == 0].any() and not r.confidence[3, 30]  # holes, the flying pixel
    assert r.confidence[25, 6]  # the kept bump: the aligned depth is its corroborated reading
    assert r.confidence[obj].any() != specular  # a specular object's pixels get no confidence
    assert 0.5 < r.confidence.mean() < 0.97


def test_corroborated_needs_agreement_within_the_bound():
    sensor = np.full((5, 5), 1.0, np.float32)
    depth = sensor.copy()
    depth[2, 2] += 0.02
    bound = np.full((5, 5), 0.01)
    ok = corroborated(depth, sensor, bound)
    assert not ok[2, 2] and ok.sum() == 24
    assert not corroborated(depth, sensor, bound, np.ones((5, 5), bool)).any()


def test_no_confidence_sigmas_means_no_confident_pixel():
    x, y, masks, obj = _scene()
    r = align_depth(x, y, masks, object_mask=obj, cfg=AlignmentConfig(confidence_sigmas=0))
    assert not r.confidence.any() and r.report.confident == 0


def test_per_mask_off_gives_the_global_depth():
    x, y, masks, obj = _scene()
    r = align_depth(x, y, masks, object_mask=obj, cfg=AlignmentConfig(per_mask=False))
    np.testing.assert_allclose(r.depth, r.depth_global, atol=1e-6)
    assert (r.report.fitted, r.report.relabelled, r.report.sensor_kept) == (0, 0, 0)
    assert any("per_mask = false" in n for n in r.report.notes)
    on = align_depth(x, y, masks, object_mask=obj)
    assert np.abs(on.depth - y)[y > 0].mean() < np.abs(r.depth - y)[y > 0].mean()  # per mask fits better
