"""Candidate camera poses: sampler geometry, hand-eye conversion, feasibility and clearance, ranking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nbs_edge.config import NbsConfig, PlanningConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse
from nbs_edge.planning.candidates import (
    CandidateGenerator,
    camera_on_sphere,
    camera_to_tcp,
    rank_by_score,
    sample_camera_poses,
)

CENTER = np.array([0.5, 0.0, 0.06])


@pytest.fixture(scope="module")
def gen(kin) -> CandidateGenerator:
    return CandidateGenerator.from_config(NbsConfig(), kinematics=kin)


def test_sampler_respects_config_ranges():
    cfg = PlanningConfig(radius_min_m=0.3, radius_max_m=0.45, polar_max_deg=50, azimuth_min_deg=-90,
                         azimuth_max_deg=30)
    T = sample_camera_poses(CENTER, cfg, 300, np.random.default_rng(0))
    offset = T[:, :3, 3] - CENTER
    r = np.linalg.norm(offset, axis=1)
    assert r.min() >= 0.3 - 1e-12 and r.max() <= 0.45 + 1e-12
    polar = np.degrees(np.arccos(offset[:, 2] / r))
    assert polar.max() <= 50 + 1e-9
    azim = np.degrees(np.arctan2(offset[:, 1], offset[:, 0]))
    assert azim.min() >= -90 - 1e-9 and azim.max() <= 30 + 1e-9
    # optical axis through the centre, image x horizontal, rigid
    np.testing.assert_allclose(T[:, :3, 2], -offset / r[:, None], atol=1e-12)
    np.testing.assert_allclose(T[:, 2, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.broadcast_to(np.eye(3), (300, 3, 3)),
                               atol=1e-12)
    assert np.all(T[:, 2, 1] <= 1e-12)  # image down never points up


def test_camera_straight_above_is_defined():
    T = camera_on_sphere(CENTER, 0.4, 0.0, 0.7)
    np.testing.assert_allclose(T[:3, 3], CENTER + [0, 0, 0.4])
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)
    assert abs(T[2, 0]) < 1e-12


def test_camera_to_tcp_inverts_hand_eye():
    T_tcp_cam = np.array(NbsConfig().hand_eye.T_tcp_camera)
    T_cam = sample_camera_poses(CENTER, PlanningConfig(), 5, np.random.default_rng(1))
    T_tcp = camera_to_tcp(T_cam, T_tcp_cam)
    np.testing.assert_allclose(T_tcp @ T_tcp_cam, T_cam, atol=1e-12)
    np.testing.assert_allclose(camera_to_tcp(T_cam[:1], np.eye(4)), T_cam[:1])
    np.testing.assert_allclose(inverse(T_tcp) @ T_cam, np.broadcast_to(T_tcp_cam, (5, 4, 4)), atol=1e-12)


def test_feasible_candidates_put_the_camera_where_asked(gen, kin):
    T_cam = sample_camera_poses(CENTER, gen.cfg, 30, np.random.default_rng(2))
    cands = gen.evaluate(T_cam)
    feasible = [c for c in cands if c.feasible]
    assert 5 <= len(feasible) < 30  # the default arc is partly out of reach of the Gen3
    T_tcp_cam = np.array(NbsConfig().hand_eye.T_tcp_camera)
    for c in feasible:
        T = kin.fk(c.q)[0] @ T_tcp_cam
        assert np.linalg.norm(T[:3, 3] - c.T_base_camera[:3, 3]) < 1e-3
        assert math.degrees(np.arccos(np.clip(T[:3, 2] @ c.T_base_camera[:3, 2], -1, 1))) < 0.5
        assert kin.within_limits(c.q[None])[0]
        assert c.reason == "ok"
    for c in cands:
        if not c.feasible:
            assert c.reason.startswith(("ik:", "clearance:"))


def test_far_camera_is_reported_infeasible(gen):
    T = camera_on_sphere(CENTER + [2.0, 0, 0], 0.4, 0.5, 0.0)
    (c,) = gen.evaluate(T)
    assert not c.feasible and c.reason.startswith("ik:")


def test_table_clearance_rejects_low_links(kin):
    # a reachable pose whose camera sits at 0.15 m: fine over a table at 0, rejected over a table at 0.12
    T_cam = camera_on_sphere(CENTER, 0.35, math.radians(80), math.radians(135))
    T_tcp_cam = np.array(NbsConfig().hand_eye.T_tcp_camera)
    low_ok = CandidateGenerator(kin, PlanningConfig(table_height_m=0.0, clearance_m=0.02), T_tcp_cam).evaluate(T_cam)[0]
    assert low_ok.feasible, low_ok.reason
    frames = kin.link_frames(low_ok.q)
    lowest = min(F[0, 2, 3] for name, F in frames.items() if name != "base_link")
    high_table = PlanningConfig(table_height_m=lowest - 0.01, clearance_m=0.02)
    blocked = CandidateGenerator(kin, high_table, T_tcp_cam).evaluate(T_cam)[0]
    assert not blocked.feasible and blocked.reason.startswith("clearance:")


def test_generate_returns_ranked_feasible(gen, kin):
    q_home = np.deg2rad([0, 15, 180, 230, 0, 55, 90])
    cands = gen.generate(CENTER, n=6, rng=np.random.default_rng(3), q_current=q_home)
    assert len(cands) == 6 and all(c.feasible for c in cands)
    times = [c.move_time_s for c in cands]
    assert times == sorted(times)
    for c in cands:  # move time is what the joint speeds need for the seeded solution
        expected = np.max(np.abs(c.q - q_home) / kin.max_joint_speed)
        assert c.move_time_s == pytest.approx(expected)


def test_generate_in_unreachable_arc_returns_empty(kin):
    far = CandidateGenerator(kin, PlanningConfig(), np.array(NbsConfig().hand_eye.T_tcp_camera))
    assert far.generate(CENTER + [3.0, 0, 0], n=3, rng=np.random.default_rng(0), max_rounds=2) == []


def test_rank_by_score_drops_infeasible_and_nan(gen):
    T_cam = sample_camera_poses(CENTER, gen.cfg, 12, np.random.default_rng(4))
    cands = gen.evaluate(T_cam)
    scores = np.arange(12, dtype=float)
    scores[3] = np.nan
    ranked = rank_by_score(cands, scores)
    assert all(c.feasible for c in ranked)
    idx = [next(i for i, c in enumerate(cands) if c is r) for r in ranked]
    finite = [i for i in idx if i != 3]
    assert finite == sorted(finite, reverse=True)
    if cands[3].feasible:
        assert idx[-1] == 3
    with pytest.raises(DataError):
        rank_by_score(cands, scores[:5])


def test_bad_config_and_input():
    with pytest.raises(DataError, match="radius"):
        sample_camera_poses(CENTER, PlanningConfig(radius_min_m=0.5, radius_max_m=0.3), 3, np.random.default_rng())
    assert sample_camera_poses(CENTER, PlanningConfig(), 0, np.random.default_rng()).shape == (0, 4, 4)
