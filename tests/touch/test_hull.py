"""The visual-hull touch surface (touch.hull): a sphere's hull against the closed form, which views carve,
typed errors, the surface_source choice, and candidates on the twin's mirror-like scene where the model's
own surface (Gaussians at the reflection depth, under the table) gives none."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, inverse, look_at
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import TouchPlanner, object_surface
from nbs_edge.touch.hull import (
    NO_GAUSSIAN,
    carve,
    hull_surface,
    model_surface_usable,
    surface_source,
    touch_surface,
)
from tests.sims.conftest import kinematics
from tests.touch.touch_models import sphere_model

CENTRE = np.array([0.5, 0.0, 0.1])
RADIUS = 0.04
CAM = PinholeCamera.from_fov(160, 120, 50.0)


def sphere_mask(T_world_camera: np.ndarray, centre: np.ndarray = CENTRE, radius: float = RADIUS) -> np.ndarray:
    """[H, W] exact silhouette of a sphere: pixels whose ray passes within ``radius`` of the centre."""
    rays = CAM.rays()  # [H, W, 3] camera frame
    c = (inverse(T_world_camera) @ np.append(centre, 1.0))[:3]
    along = rays @ c
    dist2 = c @ c - along**2
    return ((dist2 <= radius**2) & (along > 0)).astype(np.float32)


def view_from(eye: np.ndarray, mask: np.ndarray | None = None, name: str = "v", up=(0.0, 0.0, 1.0)) -> TrainingView:
    T = look_at(eye, CENTRE, up)
    m = sphere_mask(T) if mask is None else mask
    return TrainingView(np.zeros((CAM.height, CAM.width, 3), np.float32), CAM, T, object_mask=m, name=name)


def fibonacci(n: int) -> np.ndarray:
    """[n, 3] unit directions spread over the upper hemisphere and a little below."""
    i = np.arange(n) + 0.5
    z = 1 - 1.2 * i / n  # z in (-0.2, 1)
    phi = np.pi * (3 - np.sqrt(5)) * i
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def test_sphere_hull_matches_the_closed_form():
    views = [view_from(CENTRE + 0.35 * d, name=f"v{k}") for k, d in enumerate(fibonacci(24))]
    voxel = 0.002
    table_z = CENTRE[2] - 0.02  # the table cuts the sphere's lower part off
    grid = carve(views, CENTRE, 0.06, voxel, table_z, min_views=2)
    s = hull_surface(grid, CENTRE)
    assert len(s.points) > 500 and np.all(s.index == NO_GAUSSIAN)
    r = np.linalg.norm(s.points - CENTRE, axis=1)
    above = s.points[:, 2] > table_z + 2 * voxel  # the base on the table is not surface; its rim is
    assert np.all(s.points[:, 2] > table_z)
    assert np.all(np.abs(r[above] - RADIUS) < 2 * voxel), (r.min(), r.max())
    radial = (s.points - CENTRE) / r[:, None]
    cos = np.einsum("ij,ij->i", s.normals, radial)[above & (s.points[:, 2] > table_z + 4 * voxel)]
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 15
    # no surface on the table plane (the base below is "full"), and the hull is solid inside
    assert not np.any(s.points[:, 2] < table_z + voxel) or np.all(r[s.points[:, 2] < table_z + voxel] > 0.8 * RADIUS)
    occ = grid.occupied
    ijk = np.round((CENTRE - grid.origin) / voxel).astype(int)
    assert occ[tuple(ijk)]


def test_a_view_that_does_not_see_a_voxel_does_not_carve_it():
    eye_a = CENTRE + np.array([0.0, 0.0, 0.5])  # sees the whole grid, mask all on
    full = view_from(eye_a, np.ones((CAM.height, CAM.width), np.float32), "a", up=(1.0, 0.0, 0.0))
    # b looks along +y at the far side of the grid with a narrow field of view and an empty mask
    narrow = PinholeCamera.from_fov(40, 40, 4.0)
    T_b = look_at(CENTRE + np.array([0.03, -0.5, 0.0]), CENTRE + np.array([0.03, 0.0, 0.0]))
    mask_b = np.zeros((40, 40), np.float32)
    mask_b[:4, :4] = 1.0  # a corner keeps the mask non-empty (an empty one does not carve at all)
    b = TrainingView(np.zeros((40, 40, 3), np.float32), narrow, T_b, object_mask=mask_b, name="b")
    grid = carve([full, b], CENTRE, 0.05, 0.004, 0.0, min_views=1)
    # brute force: b sees a voxel when it projects into its image in front of it
    n = grid.occupied.shape
    ijk = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).reshape(-1, 3)
    pts = grid.centres(ijk)
    seen_b, carved_b = [], []
    for p in pts:
        pc = (inverse(T_b) @ np.append(p, 1.0))[:3]
        u, v = narrow.fx * pc[0] / pc[2] + narrow.cx, narrow.fy * pc[1] / pc[2] + narrow.cy
        seen = bool(pc[2] > 0 and 0 <= u < 40 and 0 <= v < 40)
        seen_b.append(seen)
        carved_b.append(seen and mask_b[int(v), int(u)] == 0)
    seen_b, carved_b = np.asarray(seen_b), np.asarray(carved_b)
    assert 0 < carved_b.sum() < seen_b.sum() < len(pts) // 2
    np.testing.assert_array_equal(grid.occupied.reshape(-1), ~carved_b)
    np.testing.assert_array_equal(grid.seen.reshape(-1), 1 + seen_b)


def test_no_mask_views_is_a_data_error_and_an_empty_hull_an_empty_surface():
    touch_view = TrainingView(None, CAM, look_at(CENTRE + [0, 0, 0.3], CENTRE, (1.0, 0.0, 0.0)),
                              depth=torch.full((CAM.height, CAM.width), 0.3), name="touch-000")
    with pytest.raises(DataError, match="none of the 1 views has an image and a non-empty object mask"):
        carve([touch_view], CENTRE, 0.05, 0.004, 0.0)
    with pytest.raises(DataError, match="none of the 0 views"):
        carve([], CENTRE, 0.05, 0.004, 0.0)
    empty = [view_from(CENTRE + 0.35 * d, np.zeros((CAM.height, CAM.width), np.float32)) for d in fibonacci(4)]
    with pytest.raises(DataError, match="none of the 4 views"):  # empty masks lost the object: they do not carve
        carve(empty, CENTRE, 0.05, 0.004, 0.0)
    # masks of a small sphere outside the grid: every voxel is carved, the surface is empty
    elsewhere = CENTRE + np.array([0.15, 0.0, 0.0])
    views = [view_from(CENTRE + 0.35 * d) for d in fibonacci(8)]
    views = [TrainingView(v.image, CAM, v.T_world_camera, object_mask=sphere_mask(v.T_world_camera, elsewhere, 0.01))
             for v in views]
    grid = carve(views, CENTRE, 0.05, 0.004, 0.0)
    assert grid.seen.min() >= 2 and not grid.occupied.any()
    s = hull_surface(grid)
    assert s.points.shape == (0, 3) and s.normals.shape == (0, 3) and len(s.index) == 0
    cfg = NbsConfig()
    assert TouchPlanner.from_config(cfg, kinematics()).generate(s) == []  # the caller gets no candidate


def test_surface_source_auto_picks_the_hull_when_the_model_is_under_the_table():
    cfg = NbsConfig()
    cfg.touch.candidates = 20
    views = [view_from(CENTRE + 0.35 * d) for d in fibonacci(12)]
    good = sphere_model(300, CENTRE, RADIUS)
    assert model_surface_usable(object_surface(good, 0.5), cfg.touch, 0.0)
    assert surface_source(good, views, cfg.touch, 0.0) == "model"
    assert len(touch_surface(good, views, cfg.touch, CENTRE, 0.0, "model").points) == 300
    mirrored = sphere_model(300, CENTRE * [1, 1, -1], RADIUS)  # the reflection: below the table
    assert not model_surface_usable(object_surface(mirrored, 0.5), cfg.touch, 0.0)
    assert surface_source(mirrored, views, cfg.touch, 0.0) == "hull"
    s = touch_surface(mirrored, views, cfg.touch, CENTRE, 0.0, "hull")
    assert len(s.points) > 100 and np.all(s.points[:, 2] > 0)
    few = sphere_model(10, CENTRE, RADIUS)  # above the table but fewer points than candidates
    assert surface_source(few, views, cfg.touch, 0.0) == "hull"
    assert surface_source(mirrored, [], cfg.touch, 0.0) == "model"  # no masks: nothing better
    cfg.touch.surface_source = "model"
    assert surface_source(mirrored, views, cfg.touch, 0.0) == "model"
    cfg.touch.surface_source = "hull"
    assert surface_source(good, views, cfg.touch, 0.0) == "hull"
    with pytest.raises(DataError, match="none of the 0 views"):
        touch_surface(good, [], cfg.touch, CENTRE, 0.0, "hull")
    with pytest.raises(DataError, match="unknown source 'mesh'"):
        touch_surface(good, views, cfg.touch, CENTRE, 0.0, "mesh")


def test_mirror_like_twin_gets_feasible_candidates_from_the_hull():
    from bench.nbv_setup import build_trial
    from bench.touch_run import TouchSizes

    sizes = TouchSizes(width=64, height=48, vision_views=6, eval_views=1, vision_steps=10, candidates=8)
    trial = build_trial("mirror-like", 100, sizes.nbv_sizes())
    cfg = trial.cfg
    cfg.touch.candidates = sizes.candidates
    model = trial.initial_model()  # lifted from the sensor depth: the mirror's points at the reflection
    table_z = cfg.planning.table_height_m
    planner = TouchPlanner.from_config(cfg, kinematics())
    own = object_surface(model, cfg.touch.min_opacity)
    assert not model_surface_usable(own, cfg.touch, table_z)
    assert planner.generate(own, rng=np.random.default_rng(0)) == []  # the bug: nothing reachable
    assert surface_source(model, trial.initial, cfg.touch, table_z) == "hull"
    s = touch_surface(model, trial.initial, cfg.touch, np.asarray(cfg.scene.object_center), table_z, "hull")
    assert np.all(s.points[:, 2] > table_z)
    cands = planner.generate(s, rng=np.random.default_rng(0))
    assert len(cands) >= cfg.touch.candidates // 2 and all(c.feasible for c in cands)
