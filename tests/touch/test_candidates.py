"""Touch candidates: object surface points, inward approach, poses, reachability with the Gen3 IK."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nbs_edge.config import NbsConfig
from nbs_edge.geometry import inverse
from nbs_edge.splat.model import Gaussians
from nbs_edge.touch.candidates import TouchPlanner, object_surface, sensor_pose, spread_sample
from tests.sims.conftest import kinematics
from tests.touch.touch_models import concat, sphere_model

CENTRE = np.array([0.5, 0.0, 0.1])


def test_surface_points_are_object_gaussians_above_the_opacity_with_outward_normals():
    obj = sphere_model(300, CENTRE, 0.04, flip_every=3)  # a third of the disc axes point inward
    faint = sphere_model(50, CENTRE, 0.04, opacity=0.2, seed=1)
    background = sphere_model(80, CENTRE + [0.2, 0, 0], 0.03, object_logit=-4.0, seed=2)
    s = object_surface(concat(obj, faint, background), min_opacity=0.5)
    np.testing.assert_array_equal(s.index, np.arange(300))
    radial = (s.points - CENTRE) / np.linalg.norm(s.points - CENTRE, axis=1, keepdims=True)
    assert np.allclose(np.einsum("ij,ij->i", s.normals, radial), 1.0, atol=1e-5)  # flipped ones turned round
    assert np.linalg.norm(s.centre - CENTRE) < 0.01  # mean of the surface points
    s2 = object_surface(obj, 0.5, centre=CENTRE + [0, 0, 0.1])  # a given centre decides the orientation
    assert np.allclose(s2.centre, CENTRE + [0, 0, 0.1])


def test_spread_sample_keeps_the_spacing():
    pts = np.random.default_rng(0).uniform(0, 0.05, (500, 3))
    idx = spread_sample(pts, 40, 0.01, np.random.default_rng(1))
    d = np.linalg.norm(pts[idx][:, None] - pts[idx][None], axis=2) + np.eye(len(idx))
    assert 10 <= len(idx) <= 40 and d.min() >= 0.01 and len(set(idx.tolist())) == len(idx)


def test_sensor_pose_approaches_along_the_inward_normal():
    p, n = np.array([0.5, 0.1, 0.2]), np.array([0.0, 0.6, 0.8])
    T = sensor_pose(p, n, 0.015, roll=0.3)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    assert np.allclose(T[:3, 2], -n)  # the gel axis points into the object
    assert np.allclose(T[:3, 3] + 0.015 * T[:3, 2], p)  # the gel tip is on the point
    x0 = sensor_pose(p, n, 0.015)[:3, 0]
    assert abs(x0[2]) < 1e-12 and np.isclose(np.arccos(x0 @ T[:3, 0]), 0.3)  # horizontal x, rolled
    Tz = sensor_pose(p, np.array([0.0, 0.0, 1.0]), 0.015)  # straight down: x from the base x axis
    assert np.allclose(Tz[:3, 2], [0, 0, -1]) and np.all(np.isfinite(Tz))


def planner(**touch) -> TouchPlanner:
    cfg = NbsConfig()
    for k, v in touch.items():
        setattr(cfg.touch, k, v)
    return TouchPlanner.from_config(cfg, kinematics())


def test_standoff_contact_and_end_poses_are_on_one_line():
    pl = planner()
    c = pl.cfg
    p, n = np.array([0.5, 0.0, 0.14]), np.array([0.0, 0.0, 1.0])
    contact, standoff, end = pl.poses(p, n, 0.0)
    T_tcp_tactile = inverse(pl.T_tactile_tcp)
    s_gel, e_gel = standoff @ T_tcp_tactile, end @ T_tcp_tactile
    tip = lambda T: T[:3, 3] + c.gel_radius_m * T[:3, 2]  # noqa: E731
    assert np.allclose(tip(contact), p)
    assert np.allclose(tip(s_gel), p + c.standoff_m * n)
    assert np.allclose(tip(e_gel), p - c.max_overtravel_m * n)
    assert np.allclose(s_gel[:3, :3], e_gel[:3, :3]) and np.allclose(contact[:3, :3], e_gel[:3, :3])
    c_gel = pl.clearance_pose(p, n, 0.0) @ T_tcp_tactile
    assert np.allclose(tip(c_gel), p + (c.standoff_m + c.clearance_m) * n) and np.allclose(c_gel[:3, :3], s_gel[:3, :3])


def test_reachability_top_bottom_and_out_of_the_box():
    pl = planner()
    model = sphere_model(400, CENTRE, 0.04)
    surf = object_surface(model, 0.5, centre=CENTRE)
    top = int(np.argmax(surf.normals[:, 2]))  # normal up: reachable from above
    bottom = int(np.argmin(surf.normals[:, 2]))  # normal down: the TCP would be under the table
    out = pl.evaluate(surf, np.array([top, bottom]))
    assert out[0].feasible and out[0].reason == "ok" and out[0].q_standoff.shape == (7,)
    assert not out[1].feasible and out[1].reason.startswith("workspace: clearance TCP")
    # a 12 mm flat object touched from above: 10 mm of overtravel would put the gel into the table
    xy = np.random.default_rng(0).uniform(-0.03, 0.03, (50, 2))
    flat = Gaussians.create(torch.tensor(np.c_[0.5 + xy[:, 0], xy[:, 1], np.full(50, 0.012)]),
                            torch.tensor([[2e-3, 2e-3, 2e-4]] * 50), None, 0.8, None, torch.full((50, 1), 4.0))
    low = object_surface(flat, 0.5, centre=(0.5, 0.0, 0.0))
    v = pl.evaluate(low, np.array([0]))[0]
    assert not v.feasible and v.reason.startswith("clearance: gel"), v.reason
    assert pl.evaluate(low, np.array([0]))[0].reason == v.reason
    pl.cfg.max_overtravel_m = 0.002  # a shallow press clears it
    assert pl.evaluate(low, np.array([0]))[0].feasible
    # the arm really reaches the standoff pose: FK of the solution
    T = kinematics().fk(out[0].q_standoff[None])[0]
    assert np.linalg.norm(T[:3, 3] - out[0].T_base_tcp_standoff[:3, 3]) < 2e-3
    T = kinematics().fk(out[0].q_clearance[None])[0]  # and the clearance pose it arrives at in joint space
    assert np.linalg.norm(T[:3, 3] - out[0].T_base_tcp_clearance[:3, 3]) < 2e-3
    far = planner()
    far.workspace = far.workspace.model_copy(update={"max_xyz": (0.9, 0.9, 0.15)})
    v = far.evaluate(surf, np.array([top]))[0]
    assert not v.feasible and "workspace" in v.reason


def test_generate_returns_reachable_spread_candidates():
    pl = planner(candidates=3)
    surf = object_surface(sphere_model(600, CENTRE, 0.05), 0.5)
    cands = pl.generate(surf, rng=np.random.default_rng(0))
    assert 1 <= len(cands) <= 3 and all(c.feasible for c in cands)
    pts = np.stack([c.point for c in cands])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts))
    assert d.min() >= pl.cfg.min_spacing_m
    assert all(c.normal[2] > -0.9 for c in cands)  # none from underneath
    assert len(pl.generate(surf, n=0)) == 0


@pytest.mark.parametrize("rows", [np.zeros(0, dtype=np.int64)])
def test_evaluate_nothing(rows):
    surf = object_surface(sphere_model(10, CENTRE, 0.04), 0.5)
    assert planner().evaluate(surf, rows) == []
