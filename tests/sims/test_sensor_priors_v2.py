"""Prior simulators v2 measured error by error: smooth warps inside segments, depth-edge bleeding, per-view
drift and disparity shift of the mono depth; object-mask tracking failures."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, distance_transform_edt

from nbs_edge.config import SimMaskConfig, SimMonoDepthConfig
from nbs_edge.sims.sensors import SimMaskGenerator, SimMonoDepth, ViewTruth
from tests.sims import test_sensor_priors

table_view = test_sensor_priors.table_view  # the same table-scene view fixture as the v1 tests

OFF = {"warp_std": 0.0, "edge_bleed_px": 0.0, "disparity_shift_std": 0.0, "view_scale_std": 0.0,
       "noise_std": 0.0, "blur_sigma_px": 0.0}


def _affine_residual(pred: np.ndarray, z: np.ndarray) -> np.ndarray:
    A = np.stack([pred, np.ones_like(pred)], 1)
    coef, *_ = np.linalg.lstsq(A, z, rcond=None)
    return A @ coef - z


def _segments(view: ViewTruth, min_px: int = 400) -> list[np.ndarray]:
    z = view.depth
    out = []
    for i in np.unique(view.instances):
        m = binary_erosion(view.instances == i, iterations=3) & (z > 0)
        if m.sum() > min_px:
            out.append(m)
    return out


def test_smooth_warps_inside_segments_defeat_a_per_segment_affine_fit(table_view):
    z = table_view.depth.astype(np.float64)

    def worst(cfg: SimMonoDepthConfig) -> tuple[float, float]:
        pred = 1.0 / SimMonoDepth(cfg).predict(None, table_view).astype(np.float64)
        rms, corr = [], []
        for m in _segments(table_view):
            r = np.zeros_like(z)
            r[m] = _affine_residual(pred[m], z[m])
            rms.append(float(np.sqrt(np.mean(r[m] ** 2))))
            both = m[:, :-1] & m[:, 1:]
            corr.append(float(np.corrcoef(r[:, :-1][both], r[:, 1:][both])[0, 1]))
        k = int(np.argmax(rms))
        return rms[k], corr[k]

    v1_rms, _ = worst(SimMonoDepthConfig(model="v1", **OFF))
    v2_rms, v2_corr = worst(SimMonoDepthConfig(model="v2", **{**OFF, "warp_std": 0.05}))
    assert v1_rms < 1e-6  # v1: one affine map per segment, recovered exactly
    assert v2_rms > 2e-3  # v2: millimetres to centimetres left after the best per-segment fit
    assert v2_corr > 0.95  # and the residual is a smooth, low-frequency warp, not noise


def test_depth_edges_bleed_over_the_configured_width(table_view):
    z = table_view.depth.astype(np.float64)
    exact = {"scale_std": 0.0, "shift_std_m": 0.0}
    inv = SimMonoDepth(SimMonoDepthConfig(model="v2", **exact, **{**OFF, "edge_bleed_px": 2.0})).predict(None,
                                                                                                        table_view)
    pred = 1.0 / inv.astype(np.float64)
    pad = np.pad(np.where(z > 0, z, 10.0), 1, mode="edge")
    step = np.max([np.abs(pad[dy:dy + z.shape[0], dx:dx + z.shape[1]] - pad[1:-1, 1:-1]) / pad[1:-1, 1:-1]
                   for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2))], axis=0)
    dist = distance_transform_edt(step <= 0.1)
    hit = z > 0
    k = np.median((z * inv)[hit & (dist > 10)])  # the relative output's scale
    err = np.abs(pred * k - z) / z
    assert err[hit & (dist > 10)].max() < 1e-5  # far from edges: the truth (everything else is off)
    assert err[hit & (dist <= 1)].mean() > 0.02  # at edges: foreground and background mixed
    assert err[hit & (dist >= 5) & (dist <= 6)].mean() < 0.2 * err[hit & (dist <= 1)].mean()  # over ~2 px
    v1 = SimMonoDepth(SimMonoDepthConfig(model="v1", **exact, **OFF)).predict(None, table_view)
    assert np.abs(1.0 / v1.astype(np.float64) * np.median((z * v1)[hit]) - z)[hit].max() < 1e-5 * z.max()


def test_disparity_shift_and_scale_drift_vary_per_view(table_view):
    z = table_view.depth.astype(np.float64)
    hit = z > 0
    cfg = SimMonoDepthConfig(model="v2", scale_std=0.0, shift_std_m=0.0, **{**OFF, "disparity_shift_std": 0.04,
                                                                              "view_scale_std": 0.1})
    mono = SimMonoDepth(cfg)
    shifts, scales = [], []
    for seed in range(60):
        view = ViewTruth(table_view.depth, table_view.instances, table_view.object_mask, seed=seed)
        inv = mono.predict(None, view).astype(np.float64)
        A = np.stack([1.0 / z[hit], np.ones(hit.sum())], 1)  # inv = a / z + b exactly
        (a, b), *_ = np.linalg.lstsq(A, inv[hit], rcond=None)
        shifts.append(b / a / np.median(1.0 / np.where(hit, z, cfg.far_m)))
        scales.append(np.log(np.median(mono.distorted_depth(view)[hit] / z[hit])))
    assert np.std(shifts) == pytest.approx(0.04, rel=0.3)
    assert np.std(scales) == pytest.approx(0.1, rel=0.3)


def test_object_mask_tracking_fails_at_the_configured_rate(table_view):
    gen = SimMaskGenerator(SimMaskConfig(model="v2", track_failure_rate=0.15, ragged_edge_px=0.5))
    truth = table_view.object_mask
    modes: dict[str | None, int] = {}
    n = 300
    for seed in range(n):
        view = ViewTruth(table_view.depth, table_view.instances, truth, seed=seed)
        mode = gen.track_failure(view)
        modes[mode] = modes.get(mode, 0) + 1
        m = gen.object_mask(view)
        iou = (m & truth).sum() / max((m | truth).sum(), 1)
        if mode is None:
            assert iou > 0.8
        elif mode == "lost":
            assert not m.any()
        elif mode == "leak":
            assert (m & ~truth & (table_view.instances != table_view.instances[truth][0])).sum() > 0.1 * truth.sum()
        else:
            assert iou < 0.75 and (m & ~truth).sum() < 0.1 * truth.sum()
    failed = n - modes.get(None, 0)
    assert failed / n == pytest.approx(0.15, abs=3 * np.sqrt(0.15 * 0.85 / n))
    assert all(modes.get(k, 0) > 0 for k in ("lost", "leak", "partial"))
    v1 = SimMaskGenerator(SimMaskConfig(model="v1", track_failure_rate=1.0))
    assert v1.track_failure(table_view) is None
