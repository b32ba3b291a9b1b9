"""Alignment on noise-free synthetic data: exact per-mask (s, t), later-wins, guards, report."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import AlignmentConfig
from nbs_edge.errors import DataError
from nbs_edge.priors.alignment import AffineFit, FitStatus, align_depth, fit_affine_groups, label_image

H, W = 60, 80


def blocks() -> np.ndarray:
    """Four non-overlapping masks [4, H, W] (quadrants minus a border that stays background)."""
    m = np.zeros((4, H, W), bool)
    m[0, 2:28, 2:38] = True
    m[1, 2:28, 42:78] = True
    m[2, 32:58, 2:38] = True
    m[3, 32:58, 42:78] = True
    return m


def synthetic(masks: np.ndarray, s: np.ndarray, t: np.ndarray, bg=(1.0, 0.0), seed=0):
    """Mono depth x and sensor depth y = s_i x + t_i inside mask i (later wins), bg outside."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.3, 1.5, (H, W)).astype(np.float32)
    labels = label_image(masks)
    S = np.where(labels >= 0, s[labels], bg[0])
    T = np.where(labels >= 0, t[labels], bg[1])
    y = (S * x.astype(np.float64) + T).astype(np.float32)
    return x, y


@pytest.mark.parametrize("robust", ["none", "huber"])
def test_per_mask_fits_recover_known_scale_and_shift(robust):
    masks = blocks()
    s = np.array([0.8, 1.3, 2.0, 0.5])
    t = np.array([0.05, -0.1, 0.2, 0.4])
    x, y = synthetic(masks, s, t, bg=(1.1, 0.03))
    r = align_depth(x, y, masks, cfg=AlignmentConfig(robust=robust))
    np.testing.assert_allclose(r.scales, s, atol=1e-6)
    np.testing.assert_allclose(r.shifts, t, atol=1e-6)
    assert abs(r.background_fit.s - 1.1) < 1e-6 and abs(r.background_fit.t - 0.03) < 1e-6
    np.testing.assert_allclose(r.depth, y, atol=1e-5)
    assert (r.report.n_masks, r.report.fitted, r.report.fell_back, r.report.empty) == (4, 4, 0, 0)
    assert r.report.background == "fitted"


def test_global_fit_matches_lstsq_and_is_clamped_at_zero():
    masks = blocks()
    x, y = synthetic(masks, np.array([0.8, 1.3, 2.0, 0.5]), np.array([0.05, -0.1, 0.2, 0.4]))
    y[:5] = 0  # holes: excluded from every fit
    r = align_depth(x, y, masks, cfg=AlignmentConfig(robust="none"))
    valid = y > 0
    A = np.stack([x[valid], np.ones(valid.sum())], 1).astype(np.float64)
    (s, t), *_ = np.linalg.lstsq(A, y[valid].astype(np.float64), rcond=None)
    assert abs(r.report.global_fit.s - s) < 1e-9 and abs(r.report.global_fit.t - t) < 1e-9
    np.testing.assert_allclose(r.depth_global, np.maximum(s * x + t, 0), atol=1e-5)
    # a fit with a negative shift drives small x below zero: clamped, never negative
    x2 = np.linspace(0.01, 1, H * W).reshape(H, W).astype(np.float32)
    r2 = align_depth(x2, (2.0 * x2 - 0.5).clip(0.001).astype(np.float32), None, cfg=AlignmentConfig(robust="none"))
    assert r2.depth_global.min() == 0.0 and (r2.depth_global == 0).any()


def test_overlapping_masks_later_wins_and_fits_use_owned_pixels():
    masks = np.zeros((2, H, W), bool)
    masks[0, 10:50, 10:70] = True  # big
    masks[1, 20:40, 20:40] = True  # later, inside the big one
    labels = label_image(masks)
    assert (labels[25, 25], labels[12, 12], labels[0, 0]) == (1, 0, -1)
    s, t = np.array([1.5, 0.7]), np.array([0.1, 0.3])
    x, y = synthetic(masks, s, t)  # y built with later-wins: the big mask's owned pixels follow (1.5, 0.1)
    r = align_depth(x, y, masks)
    np.testing.assert_allclose(r.scales, s, atol=1e-6)
    np.testing.assert_allclose(r.shifts, t, atol=1e-6)
    np.testing.assert_allclose(r.depth, y, atol=1e-5)


def test_label_image_matches_a_python_loop():
    rng = np.random.default_rng(3)
    masks = rng.random((300, 20, 30)) < 0.02  # > 255 masks: wider dtype path
    ref = np.full((20, 30), -1)
    for i, m in enumerate(masks):
        ref[m] = i
    obj = rng.random((20, 30)) < 0.1
    ref_obj = ref.copy()
    ref_obj[obj] = 300
    np.testing.assert_array_equal(label_image(masks), ref)
    np.testing.assert_array_equal(label_image(masks, obj), ref_obj)


def test_masks_without_enough_sensor_pixels_fall_back_to_global_and_are_counted():
    masks = blocks()
    x, y = synthetic(masks, np.array([0.8, 1.3, 2.0, 0.5]), np.array([0.05, -0.1, 0.2, 0.4]))
    y[2:28, 2:38] = 0  # mask 0: no sensor depth at all
    y[2:28, 42:78] = 0  # mask 1: 40 sensor pixels (< 50)
    y[2:6, 42:52] = (1.3 * x[2:6, 42:52] - 0.1)
    empty = np.zeros((1, H, W), bool)
    empty[0, 40:45, 50:55] = True  # fully covered by the later mask 3 below
    masks = np.concatenate([empty, masks])
    r = align_depth(x, y, masks, cfg=AlignmentConfig(min_valid_pixels=50))
    g = r.report.global_fit
    assert list(r.status) == [FitStatus.EMPTY, FitStatus.FALLBACK, FitStatus.FALLBACK, FitStatus.FITTED,
                              FitStatus.FITTED]
    assert (r.report.fitted, r.report.fell_back, r.report.empty) == (2, 2, 1)
    np.testing.assert_allclose(r.scales[1:3], [g.s, g.s])
    np.testing.assert_allclose(r.depth[2:28, 2:38], np.maximum(g.s * x[2:28, 2:38] + g.t, 0), atol=1e-5)
    # with a lower threshold the 40-pixel mask is fitted exactly
    r2 = align_depth(x, y, masks, cfg=AlignmentConfig(min_valid_pixels=30))
    assert r2.status[2] == FitStatus.FITTED and abs(r2.scales[2] - 1.3) < 1e-6


def test_degenerate_and_negative_scale_masks_fall_back():
    masks = blocks()
    x, y = synthetic(masks, np.array([0.8, -1.0, 2.0, 0.5]), np.array([0.05, 2.0, 0.2, 0.4]))
    x[32:58, 2:38] = 0.7  # constant mono depth in mask 2: s undetermined
    r = align_depth(x, y, masks)
    assert r.status[1] == FitStatus.FALLBACK  # s < 0 on an ordinary mask is refused
    assert r.status[2] == FitStatus.FALLBACK
    assert r.status[0] == FitStatus.FITTED and r.status[3] == FitStatus.FITTED


def test_object_mask_wins_is_fitted_and_constrained_to_nonnegative_scale():
    masks = blocks()
    obj = np.zeros((H, W), bool)
    obj[10:50, 30:50] = True  # straddles all four masks, comes last
    s, t = np.array([0.8, 1.3, 2.0, 0.5, 1.7]), np.array([0.05, -0.1, 0.2, 0.4, 0.02])
    x, y = synthetic(np.concatenate([masks, obj[None]]), s, t)
    r = align_depth(x, y, masks, object_mask=obj)
    assert r.report.object == "fitted"
    assert abs(r.object_fit.s - 1.7) < 1e-6 and abs(r.object_fit.t - 0.02) < 1e-6
    assert (r.labels[obj] == 4).all()
    np.testing.assert_allclose(r.depth, y, atol=1e-5)
    # reversed depth order on the object: s < 0 -> refitted with s = 0 (t = median)
    y2 = y.copy()
    y2[obj] = (-0.5 * x[obj] + 1.5).astype(np.float32)
    r2 = align_depth(x, y2, masks, object_mask=obj)
    assert r2.report.object == "clamped" and r2.object_fit.s == 0.0
    assert abs(r2.object_fit.t - np.median(y2[obj])) < 1e-6


def test_specular_object_takes_the_background_fit():
    masks = blocks()
    obj = np.zeros((H, W), bool)
    obj[20:40, 30:50] = True
    x, y = synthetic(masks, np.array([0.8, 1.3, 2.0, 0.5]), np.array([0.05, -0.1, 0.2, 0.4]), bg=(1.2, 0.1))
    y[obj] = 5.0  # the sensor sees the mirror image, far away
    r = align_depth(x, y, masks, object_mask=obj, cfg=AlignmentConfig(specular_object=True))
    assert r.report.object == "specular"
    assert abs(r.object_fit.s - 1.2) < 1e-6 and abs(r.object_fit.t - 0.1) < 1e-6
    np.testing.assert_allclose(r.depth[obj], 1.2 * x[obj] + 0.1, atol=1e-5)


def test_frame_without_sensor_depth_falls_back_and_says_so():
    masks = blocks()
    x = np.random.default_rng(0).uniform(0.5, 1.0, (H, W)).astype(np.float32)
    zero = np.zeros((H, W), np.float32)
    r = align_depth(x, zero, masks)
    assert r.report.no_sensor_depth and r.report.global_source == "identity"
    assert r.report.fell_back == 4 and r.report.fitted == 0
    assert any("sensor depth" in n for n in r.report.notes)
    np.testing.assert_allclose(r.depth, x, atol=1e-6)
    prev = AffineFit(2.0, 0.1, 1000)
    r2 = align_depth(x, zero, masks, previous_global=prev)
    assert r2.report.global_source == "previous"
    np.testing.assert_allclose(r2.depth, 2.0 * x + 0.1, atol=1e-5)


def test_relative_inverse_depth_is_converted_before_alignment():
    masks = blocks()
    rng = np.random.default_rng(1)
    z = rng.uniform(0.3, 1.0, (H, W))
    disp = (0.2 / z + 0.05).astype(np.float64)  # affine map of true inverse depth
    r = align_depth(disp.astype(np.float32), z.astype(np.float32), masks, kind="relative_inverse")
    assert r.report.conversion == "inverse_fitted"
    np.testing.assert_allclose(r.depth_mono, z, rtol=1e-5)
    np.testing.assert_allclose(r.depth, z, rtol=1e-5)
    r0 = align_depth(disp.astype(np.float32), np.zeros((H, W), np.float32), masks, kind="relative_inverse")
    assert r0.report.conversion == "inverse_unscaled" and r0.report.no_sensor_depth


@pytest.mark.parametrize("bad", [np.zeros((4, H, W + 1), bool), np.zeros((H, W), bool), np.full((2, H, W), 0.5)])
def test_masks_of_the_wrong_size_or_kind_are_a_data_error(bad):
    x = np.ones((H, W), np.float32)
    with pytest.raises(DataError, match="masks"):
        align_depth(x, x, bad, view_id="v7")


def test_wrong_mono_or_object_shape_is_a_data_error():
    x = np.ones((H, W), np.float32)
    with pytest.raises(DataError, match="monocular depth"):
        align_depth(np.ones((H, W + 2), np.float32), x, None)
    with pytest.raises(DataError, match="object mask"):
        align_depth(x, x, None, object_mask=np.zeros((H + 1, W), bool))


def test_group_fit_against_lstsq_per_group():
    rng = np.random.default_rng(5)
    G = 7
    g = rng.integers(0, G, 5000)
    x = rng.uniform(0, 2, 5000)
    y = 1.5 * x + 0.2 + rng.normal(0, 0.05, 5000) + g * 0.1
    fits = fit_affine_groups(x, y, g, G, robust="none")
    for k in range(G):
        sel = g == k
        (s, t), *_ = np.linalg.lstsq(np.stack([x[sel], np.ones(sel.sum())], 1), y[sel], rcond=None)
        assert abs(fits.s[k] - s) < 1e-9 and abs(fits.t[k] - t) < 1e-9
        assert fits.count[k] == sel.sum()
