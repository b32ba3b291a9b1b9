"""Batched IK: round trips, limits, unreachable targets, seeds, and the after-solver verification."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.geometry import rotation_angle
from nbs_edge.planning.kinematics import Gen3Kinematics, wrap_angles
from tests.planning.test_fk import urdf_chain_numpy

POS_TOL = 1e-3
ROT_TOL = math.radians(0.5)


def _random_q(rng, n, kin):
    lo, hi = kin.joint_limits[:, 0] * 0.9, kin.joint_limits[:, 1] * 0.9
    lo = np.where(np.isin(np.arange(7), [0, 2, 4, 6]), -math.pi, lo)
    hi = np.where(np.isin(np.arange(7), [0, 2, 4, 6]), math.pi, hi)
    return rng.uniform(lo, hi, (n, 7))


def test_ik_round_trip_reproduces_targets_within_limits(kin):
    q_true = _random_q(np.random.default_rng(0), 24, kin)
    targets = kin.fk(q_true)
    res = kin.ik(targets)
    assert res.feasible.all()
    for i in range(len(targets)):
        T = urdf_chain_numpy(res.q[i])  # independent FK
        assert np.linalg.norm(T[:3, 3] - targets[i, :3, 3]) < POS_TOL
        assert rotation_angle(T[:3, :3].T @ targets[i, :3, :3]) < ROT_TOL
    assert kin.within_limits(res.q).all()
    assert np.all(res.err_pos < POS_TOL) and np.all(res.err_rot < ROT_TOL)


def test_unreachable_target_is_infeasible(kin):
    targets = kin.fk(_random_q(np.random.default_rng(1), 3, kin))
    targets[:, :3, 3] = [[2.0, 0.0, 0.3], [0.0, -2.0, 0.5], [1.5, 1.5, 0.2]]  # 2 m and more away
    res = kin.ik(targets)
    assert not res.feasible.any()
    assert np.all(res.err_pos > 0.5)


def test_mixed_batch_keeps_order(kin):
    targets = kin.fk(_random_q(np.random.default_rng(2), 4, kin))
    targets[1, :3, 3] = [0.0, 2.0, 0.0]
    res = kin.ik(targets)
    np.testing.assert_array_equal(res.feasible, [True, False, True, True])


def test_seed_picks_the_nearby_solution(kin):
    q_true = _random_q(np.random.default_rng(3), 5, kin)
    targets = kin.fk(q_true)
    res = kin.ik(targets, q_seed=q_true + 0.02)
    assert res.feasible.all()
    np.testing.assert_allclose(res.q, q_true, atol=0.05)  # redundant arm: a null-space neighbour


class _LyingSolver:
    """A solver that claims convergence for whatever it returns."""

    answer: torch.Tensor

    def __init__(self, chain, retry_configs, **kwargs):
        self.num_retries = retry_configs.shape[0]

    def solve(self, target):
        M = target.get_matrix().shape[0]
        sols = _LyingSolver.answer.reshape(1, 1, 7).repeat(M, self.num_retries, 1)
        return type("Sol", (), {"solutions": sols, "converged_any": torch.ones(M, dtype=torch.bool)})()


def test_solver_claims_are_verified(kin, monkeypatch):
    q_out_of_limits = np.array([0.3, 2.40, 0.1, 1.0, 0.2, 0.5, 0.0])  # j2 beyond the 2.24 planning limit
    target_reached_outside_limits = kin.fk(q_out_of_limits)
    target_missed = kin.fk(np.array([0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0]))
    monkeypatch.setattr(kin.pk, "PseudoInverseIK", _LyingSolver)
    _LyingSolver.answer = torch.from_numpy(q_out_of_limits)
    res = kin.ik(np.concatenate([target_reached_outside_limits, target_missed]))
    assert not res.feasible.any()
    assert res.err_pos[0] < 1e-9 and res.err_pos[1] > 0.01


def test_tolerances_come_from_config(monkeypatch):
    from nbs_edge.config import PlanningConfig

    q = np.array([0.1, 0.4, -0.2, 1.2, 0.3, 0.6, 0.1])
    for tol, expected in [(1e-3, True), (5e-5, False)]:
        kin = Gen3Kinematics(PlanningConfig(ik_retries=2, pos_tolerance_m=tol))
        target = kin.fk(q)
        target[0, :3, 3] += [1e-4, 0.0, 0.0]  # the solver's answer q misses by exactly 0.1 mm
        monkeypatch.setattr(kin.pk, "PseudoInverseIK", _LyingSolver)
        _LyingSolver.answer = torch.from_numpy(q)
        res = kin.ik(target)
        assert res.feasible[0] == expected
        assert res.err_pos[0] == pytest.approx(1e-4, rel=1e-6)


def test_wrap_angles():
    q = np.deg2rad([0, 15, 180, 230, 0, 55, 90])
    w = wrap_angles(q)
    np.testing.assert_allclose(np.rad2deg(w), [0, 15, 180, -130, 0, 55, 90], atol=1e-9)
    ref = np.array([3.0, 0, 3.0, 0, 0, 0, -3.0])
    w = wrap_angles(np.array([-3.0, 0, 3.1, 0, 0, 0, 3.0]), ref)
    np.testing.assert_allclose(w, [-3.0 + 2 * math.pi, 0, 3.1, 0, 0, 0, 3.0 - 2 * math.pi])


def test_bad_targets_are_typed_errors(kin):
    with pytest.raises(DataError, match="shape"):
        kin.ik(np.zeros((2, 3, 4)))
    T = np.repeat(np.eye(4)[None], 2, 0)
    T[1, 0, 0] = np.nan
    with pytest.raises(DataError, match="NaN"):
        kin.ik(T)
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(DataError, match="orthonormal"):
        kin.ik(T)
    assert kin.ik(np.zeros((0, 4, 4))).q.shape == (0, 7)


def test_reach_sphere_holds_every_configuration(kin):
    q = np.random.default_rng(5).uniform(-math.pi, math.pi, (20000, 7))
    assert not kin.out_of_reach(kin.fk(q)).any()
    far = kin.fk(np.zeros(7))
    far[0, :3, 3] = [2.0, 0.0, 0.3]
    assert kin.out_of_reach(far).all()
