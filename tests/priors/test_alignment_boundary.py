"""Boundary correction by the sensor: relabelling leaked mask pixels, keeping corroborated readings."""

from __future__ import annotations

import numpy as np

from nbs_edge.config import AlignmentConfig
from nbs_edge.priors.alignment import align_depth, label_image
from nbs_edge.priors.relabel import keep_sensor_readings, relabel_by_sensor, supported_readings

H, W = 40, 60
S, T = np.array([0.8, 1.0]), np.array([0.3, -0.1])  # the fits differ by 0.2-0.3 m on x in [0.5, 1]


def two_halves(leak: int = 0):
    """Mono x, noise-free sensor y with a true boundary at column 30; masks whose left one leaks ``leak`` columns."""
    rows, cols = np.mgrid[0:H, 0:W]
    x = (0.5 + 0.4 * cols / W + 0.1 * rows / H).astype(np.float32)  # a smooth slanted surface
    truth = np.zeros((2, H, W), bool)
    truth[0, :, :30] = True
    truth[1, :, 30:] = True
    y = np.where(truth[0], S[0] * x + T[0], S[1] * x + T[1]).astype(np.float32)
    given = truth.copy()
    given[0, :, 30:30 + leak] = True
    given[1, :, 30:30 + leak] = False
    return x, y, given


def test_leaked_pixels_move_to_the_mask_whose_fit_explains_their_reading():
    x, y, masks = two_halves(leak=2)
    off = align_depth(x, y, masks, cfg=AlignmentConfig(relabel_sigmas=0))
    on = align_depth(x, y, masks, cfg=AlignmentConfig())
    leaked = np.zeros((H, W), bool)
    leaked[:, 30:32] = True
    err_off = np.abs(off.depth - y)[leaked]
    err_on = np.abs(on.depth - y)[leaked]
    assert err_off.min() > 0.02  # the left fit applied to right-half pixels: centimetres off
    assert on.report.relabelled == leaked.sum() and off.report.relabelled == 0
    assert (on.labels[leaked] == 1).all() and (on.labels[:, :30] == 0).all()
    assert err_on.max() < 0.05 * err_off.min()
    np.testing.assert_allclose(on.depth[leaked], on.scales[1] * x[leaked] + on.shifts[1], atol=1e-6)
    assert on.report.sensor_kept == 0  # every contradiction was explained by a neighbour's fit


def test_the_cameras_noise_model_sets_what_counts_as_a_contradiction():
    """sigma(z) comes from the caller (camera.depth_noise_*): a noisy camera's readings cannot overrule the fit."""
    x, y, masks = two_halves(leak=2)
    precise = align_depth(x, y, masks, sensor_noise=(0.002, 0.004))
    noisy = align_depth(x, y, masks, sensor_noise=(0.2, 0.0))  # 3 sigma = 0.6 m: every reading is "within noise"
    assert precise.report.relabelled == 2 * H and noisy.report.relabelled == 0


def test_noise_free_consistent_data_is_left_alone():
    x, y, masks = two_halves(leak=0)
    r = align_depth(x, y, masks)
    assert (r.report.relabelled, r.report.sensor_kept) == (0, 0)
    np.testing.assert_allclose(r.depth, y, atol=1e-5)


def test_a_lone_wrong_reading_changes_nothing():
    x, y, masks = two_halves()
    y = y.copy()
    y[10, 10] = 3.0  # flying pixel: no neighbour's fit explains it, no neighbouring reading supports it
    r = align_depth(x, y, masks)
    assert (r.report.relabelled, r.report.sensor_kept) == (0, 0)
    assert abs(r.depth[10, 10] - (S[0] * x[10, 10] + T[0])) < 1e-4


def test_a_corroborated_reading_no_fit_explains_is_kept_unless_disabled():
    x, y, masks = two_halves()
    y = y.copy()
    y[10:13, 10:13] += 0.05  # a 3x3 bump the mono depth missed; every reading has supporting neighbours
    r = align_depth(x, y, masks)
    assert r.report.sensor_kept == 9
    np.testing.assert_array_equal(r.depth[10:13, 10:13], y[10:13, 10:13])
    r_off = align_depth(x, y, masks, cfg=AlignmentConfig(keep_sensor=False))
    assert r_off.report.sensor_kept == 0
    assert np.abs(r_off.depth[10:13, 10:13] - y[10:13, 10:13]).min() > 0.04


def test_specular_object_pixels_are_frozen():
    x, y, masks = two_halves()
    obj = np.zeros((H, W), bool)
    obj[15:25, 20:40] = True
    y = y.copy()
    y[obj] = 4.0  # the sensor sees the mirror image
    r = align_depth(x, y, masks, object_mask=obj, cfg=AlignmentConfig(specular_object=True))
    assert r.report.object == "specular" and r.report.sensor_kept == 0
    assert (r.labels[obj] == 2).all()
    np.testing.assert_allclose(r.depth[obj], r.background_fit.s * x[obj] + r.background_fit.t, atol=1e-5)


def brute_relabel(x, z, groups, s, t, bound, radius):
    out = groups.copy()
    n = 0
    for i in range(H):
        for j in range(W):
            if z[i, j] <= 0 or x[i, j] <= 0:
                continue
            best_e = abs(s[groups[i, j]] * x[i, j] + t[groups[i, j]] - z[i, j])
            if best_e <= bound[i, j]:
                continue
            best_g = groups[i, j]
            for di in range(-radius, radius + 1):
                for dj in range(-radius, radius + 1):
                    g = groups[min(max(i + di, 0), H - 1), min(max(j + dj, 0), W - 1)]
                    e = abs(s[g] * x[i, j] + t[g] - z[i, j])
                    if e < best_e:
                        best_e, best_g = e, g
            if best_e <= bound[i, j]:
                out[i, j] = best_g
                n += 1
    return out, n


def test_relabel_and_support_match_python_loops():
    rng = np.random.default_rng(5)
    masks = rng.random((6, H, W)) < 0.3
    groups = np.where((lab := label_image(masks)) >= 0, lab, 6)
    s, t = rng.uniform(0.5, 1.5, 7), rng.uniform(-0.2, 0.2, 7)
    x = rng.uniform(0.3, 1.0, (H, W))
    z = np.where(rng.random((H, W)) < 0.9, s[rng.integers(0, 7, (H, W))] * x + t[rng.integers(0, 7, (H, W))], 0.0)
    bound = np.full((H, W), 0.03)
    got, n = relabel_by_sensor(x, z, groups, s, t, bound, 2)
    ref, n_ref = brute_relabel(x, z, groups, s, t, bound, 2)
    assert n == n_ref > 0
    np.testing.assert_array_equal(got, ref)
    sup = supported_readings(z, bound)
    for i, j in [(0, 0), (5, 7), (H - 1, W - 1), (20, 30), (13, 44)]:
        nb = [z[a, b] for a in range(max(i - 1, 0), min(i + 2, H)) for b in range(max(j - 1, 0), min(j + 2, W))
              if (a, b) != (i, j)]
        assert sup[i, j] == (z[i, j] > 0 and any(v > 0 and abs(v - z[i, j]) <= 0.03 for v in nb))
    depth = np.full((H, W), 0.5)
    kept_depth, kept = keep_sensor_readings(depth, z, bound)
    expect = (z > 0) & (np.abs(depth - z) > 0.03) & supported_readings(z, 2 * bound)
    assert kept == expect.sum()
    np.testing.assert_array_equal(kept_depth, np.where(expect, z, depth))
