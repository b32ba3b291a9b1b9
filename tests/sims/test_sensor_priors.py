"""Mono-depth and mask simulators: per-object affine errors, fault rates, point prompts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from nbs_edge.config import SimMaskConfig, SimMonoDepthConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import look_at
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.scenes import build_scene
from nbs_edge.sims.sensors import SimMaskGenerator, SimMonoDepth, ViewTruth
from nbs_edge.sims.world import sim_intrinsics
from tests.sims.conftest import fast_cfg


@pytest.fixture(scope="module")
def table_view() -> ViewTruth:
    scene = build_scene("table", seed=2)
    c = scene.object_center
    T = look_at(c + np.array([-0.25, 0.05, 0.3]), c)
    cfg = fast_cfg()
    cfg.camera.width, cfg.camera.height = 160, 120
    gt = Renderer(scene).render(sim_intrinsics(cfg), T)
    return ViewTruth.from_render(gt, seed=11)


def _lstsq_residual(x: np.ndarray, y: np.ndarray) -> float:
    A = np.stack([x, np.ones_like(x)], 1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(np.sqrt(np.mean((A @ coef - y) ** 2)))


def test_mono_depth_affine_error_is_per_object(table_view):
    mono = SimMonoDepth(SimMonoDepthConfig(model="v1", scale_std=0.15, shift_std_m=0.05, blur_sigma_px=1.0, noise_std=0.0))
    inv = mono.predict(np.zeros((*table_view.shape, 3), np.uint8), table_view)
    assert inv.dtype == np.float32 and np.all(np.isfinite(inv)) and inv.min() > 0 and inv.max() == pytest.approx(1.0)
    pred = 1.0 / inv.astype(np.float64)  # relative depth, affine in true depth per segment
    z = table_view.depth.astype(np.float64)
    per_object, masks = [], []
    for i in np.unique(table_view.instances):
        m = binary_erosion(table_view.instances == i, iterations=3) & (z > 0)  # away from the blur at edges
        if m.sum() > 200:
            per_object.append(_lstsq_residual(pred[m], z[m]))
            masks.append(m)
    assert len(masks) >= 3  # table, the two objects (and walls)
    union = np.any(masks, axis=0)
    global_res = _lstsq_residual(pred[union], z[union])
    assert max(per_object) < 2e-3  # metres: recovered per object
    assert global_res > 10 * max(per_object)  # a single global fit cannot


def test_mono_depth_is_deterministic_per_view_seed(table_view):
    mono = SimMonoDepth()
    a = mono.predict(None, table_view)
    b = mono.predict(None, table_view)
    other = ViewTruth(table_view.depth, table_view.instances, table_view.object_mask, seed=12)
    assert np.array_equal(a, b)
    assert not np.allclose(a, mono.predict(None, other))
    with pytest.raises(DataError, match="shape"):
        mono.predict(np.zeros((10, 10, 3), np.uint8), table_view)


def _tiles(n_rows: int, n_cols: int, h: int = 12, w: int = 12, gap: int = 0, pair: bool = False) -> np.ndarray:
    """Instance map of rectangles; ``pair``: horizontally touching dominoes separated from each other."""
    inst = np.zeros((n_rows * (h + gap), n_cols * (w + gap) * (2 if pair else 1)), np.int32)
    k = 1
    for r in range(n_rows):
        for c in range(n_cols):
            y, x = r * (h + gap), c * (w + gap) * (2 if pair else 1)
            inst[y:y + h, x:x + w] = k
            k += 1
            if pair:
                inst[y:y + h, x + w:x + 2 * w] = k
                k += 1
    return inst


def _view(inst: np.ndarray, seed: int) -> ViewTruth:
    return ViewTruth(np.ones(inst.shape, np.float32), inst, inst == 1, seed)


def test_over_segmentation_rate():
    inst = _tiles(6, 6, gap=2)
    gen = SimMaskGenerator(SimMaskConfig(over_segmentation_rate=0.3, under_segmentation_rate=0.0,
                                         spurious_per_view=0.0, ragged_edge_px=0.0, min_area_px=10))
    split = total = 0
    for seed in range(60):
        masks = gen.generate(None, _view(inst, seed))
        for i in range(1, 37):
            inside = [m for m in masks if m[inst == i].any()]
            assert all(not (m & (inst != i)).any() for m in inside)  # never leaves its instance
            split += len(inside) == 2
            total += 1
    rate = split / total
    assert rate == pytest.approx(0.3, abs=3 * np.sqrt(0.3 * 0.7 / total))


def test_under_segmentation_rate_on_touching_pairs():
    inst = _tiles(6, 3, gap=3, pair=True)  # 18 isolated pairs of touching instances
    gen = SimMaskGenerator(SimMaskConfig(over_segmentation_rate=0.0, under_segmentation_rate=0.25,
                                         spurious_per_view=0.0, ragged_edge_px=0.0, min_area_px=10))
    merged = total = 0
    for seed in range(60):
        masks = gen.generate(None, _view(inst, seed))
        for a in range(1, 37, 2):
            merged += any(m[inst == a].all() and m[inst == a + 1].all() for m in masks)
            total += 1
    rate = merged / total
    assert rate == pytest.approx(0.25, abs=3 * np.sqrt(0.25 * 0.75 / total))


def test_spurious_masks_rate_and_ragged_edges():
    inst = _tiles(3, 4, h=20, w=20, gap=4)
    gen = SimMaskGenerator(SimMaskConfig(over_segmentation_rate=0.0, under_segmentation_rate=0.0,
                                         spurious_per_view=1.5, ragged_edge_px=0.0, min_area_px=10))
    extra = [len(gen.generate(None, _view(inst, s))) - 12 for s in range(150)]
    assert np.mean(extra) == pytest.approx(1.5, abs=3 * np.sqrt(1.5 / 150))
    ragged = SimMaskGenerator(SimMaskConfig(over_segmentation_rate=0.0, under_segmentation_rate=0.0,
                                            spurious_per_view=0.0, ragged_edge_px=1.5, min_area_px=10))
    masks = ragged.generate(None, _view(inst, 3))
    assert len(masks) == 12
    for m in masks:
        best = max(((m & (inst == i)).sum() / (m | (inst == i)).sum()) for i in range(1, 13))
        assert 0.6 < best < 1.0  # ragged, yet clearly the instance


def test_min_area_and_point_prompt(table_view):
    gen = SimMaskGenerator(SimMaskConfig(ragged_edge_px=0.0))
    ids, counts = np.unique(table_view.instances, return_counts=True)
    big = int(ids[np.argmax(counts)])
    v, u = np.argwhere(table_view.instances == big)[0]
    assert np.array_equal(gen.point_prompt(table_view, (u + 0.5, v + 0.5)), table_view.instances == big)
    assert np.array_equal(gen.object_mask(table_view), table_view.object_mask)
    with pytest.raises(DataError, match="outside"):
        gen.point_prompt(table_view, (-1, 5))
    tiny = np.zeros((30, 30), np.int32)
    tiny[:2, :2] = 5
    tiny[10:25, 10:25] = 6
    masks = SimMaskGenerator(SimMaskConfig(over_segmentation_rate=0, under_segmentation_rate=0,
                                           spurious_per_view=0, ragged_edge_px=0, min_area_px=10)).generate(
        None, _view(tiny, 0))
    assert len(masks) == 1 and masks[0].sum() == 225
