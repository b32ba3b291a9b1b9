"""Robust (Huber IRLS) alignment: 20 % outliers in a mask, against plain least squares and scipy."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from nbs_edge.config import AlignmentConfig
from nbs_edge.priors.alignment import align_depth, fit_affine_groups

H, W = 60, 80
S_TRUE, T_TRUE = 1.25, 0.08


def outlier_view(seed: int = 0):
    """One mask covering the image centre; 20 % of its sensor pixels are flying pixels far behind."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.4, 1.2, (H, W)).astype(np.float32)
    y = (S_TRUE * x + T_TRUE + rng.normal(0, 0.002, (H, W))).astype(np.float32)
    mask = np.zeros((1, H, W), bool)
    mask[0, 10:50, 10:70] = True
    idx = np.flatnonzero(mask[0].ravel())
    bad = rng.choice(idx, int(0.2 * idx.size), replace=False)
    yf = y.ravel()
    yf[bad] = rng.uniform(1.8, 2.0, bad.size).astype(np.float32)  # the background wall seen through
    return x, yf.reshape(H, W), mask


def test_huber_fit_stays_within_two_percent_where_least_squares_does_not():
    x, y, mask = outlier_view()
    robust = align_depth(x, y, mask, cfg=AlignmentConfig(robust="huber", huber_delta_m=0.01))
    plain = align_depth(x, y, mask, cfg=AlignmentConfig(robust="none"))
    err_robust = abs(robust.scales[0] - S_TRUE) / S_TRUE
    err_plain = abs(plain.scales[0] - S_TRUE) / S_TRUE
    assert err_robust < 0.02, err_robust
    assert err_plain > 0.02, err_plain
    # the aligned depth inside the mask follows the true surface, not the outliers
    truth = S_TRUE * x + T_TRUE
    inside = mask[0]
    assert np.median(np.abs(robust.depth - truth)[inside]) < np.median(np.abs(plain.depth - truth)[inside])


def test_irls_converges_to_the_huber_minimiser_of_scipy():
    x, y, mask = outlier_view(seed=1)
    sel = mask[0] & (y > 0)
    xs, ys = x[sel].astype(np.float64), y[sel].astype(np.float64)
    delta = 0.01
    fit = fit_affine_groups(xs, ys, np.zeros(xs.size, np.intp), 1, robust="huber", delta=delta, iterations=200,
                            tol=1e-13)
    ref = least_squares(lambda p: p[0] * xs + p[1] - ys, x0=[1.0, 0.0], loss="huber", f_scale=delta,
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert abs(fit.s[0] - ref.x[0]) < 1e-5 and abs(fit.t[0] - ref.x[1]) < 1e-5


def test_robust_fits_are_independent_per_mask():
    """Outliers in one mask must not move the fit of another (vectorised weights stay per group)."""
    x, y, mask = outlier_view()
    second = np.zeros((1, H, W), bool)
    second[0, 52:58, 5:75] = True
    y2 = y.copy()
    y2[second[0]] = 0.6 * x[second[0]] + 0.3
    r = align_depth(x, y2, np.concatenate([mask, second]))
    assert abs(r.scales[1] - 0.6) < 1e-6 and abs(r.shifts[1] - 0.3) < 1e-6
    assert abs(r.scales[0] - S_TRUE) / S_TRUE < 0.02
