"""FK of the Gen3 model against GEN3.md's reference poses and two independent chain products."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nbs_edge.geometry import axis_angle_to_matrix, make_pose

PI = math.pi
# GEN3.md chain table: (xyz, rpy) per joint, then the fixed end-effector joint
TABLE = [
    ((0, 0, 0.15643), (PI, 0, 0)),
    ((0, 0.005375, -0.12838), (PI / 2, 0, 0)),
    ((0, -0.21038, -0.006375), (-PI / 2, 0, 0)),
    ((0, 0.006375, -0.21038), (PI / 2, 0, 0)),
    ((0, -0.20843, -0.006375), (-PI / 2, 0, 0)),
    ((0, 0.00017505, -0.10593), (PI / 2, 0, 0)),
    ((0, -0.10593, -0.00017505), (-PI / 2, 0, 0)),
]
EE = ((0, 0, -0.061525), (PI, 0, 0))
# GEN3.md user-guide DH rows (alpha, d, theta offset); row 0 has no joint
DH = [(PI, 0.0, 0.0), (PI / 2, -(0.1564 + 0.1284), 0.0), (PI / 2, -(0.0054 + 0.0064), PI),
      (PI / 2, -(0.2104 + 0.2104), PI), (PI / 2, -(0.0064 + 0.0064), PI), (PI / 2, -(0.2084 + 0.1059), PI),
      (PI / 2, 0.0, PI), (PI, -(0.1059 + 0.0615), PI)]

DH_ROUNDING_BOUND_M = (abs(0.15643 + 0.12838 - 0.2848) + abs(0.005375 + 0.006375 - 0.0118)
                       + abs(2 * 0.21038 - 0.4208) + abs(2 * 0.006375 - 0.0128) + abs(0.20843 + 0.10593 - 0.3143)
                       + abs(0.10593 + 0.061525 - 0.1674) + 2 * 0.00017505)


def _rot(axis: int, a: float) -> np.ndarray:
    v = np.zeros(3)
    v[axis] = a
    return axis_angle_to_matrix(v)


def _origin(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    return make_pose(_rot(2, y) @ _rot(1, p) @ _rot(0, r), xyz)


def urdf_chain_numpy(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for (xyz, rpy), qi in zip(TABLE, q, strict=True):
        T = T @ _origin(xyz, rpy) @ make_pose(_rot(2, qi), np.zeros(3))
    return T @ _origin(*EE)


def dh_chain(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for i, (alpha, d, off) in enumerate(DH):
        theta = off + (q[i - 1] if i > 0 else 0.0)
        T = T @ make_pose(_rot(2, theta), [0, 0, 0]) @ make_pose(np.eye(3), [0, 0, d]) @ make_pose(_rot(0, alpha), [0, 0, 0])
    return T


def test_fk_zero_pose(kin):
    T = kin.fk(np.zeros(7))[0]
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.024850, 1.187385], atol=5e-7)


def test_fk_factory_home(kin):
    T = kin.fk(np.deg2rad([0, 15, 180, 230, 0, 55, 90]))[0]
    np.testing.assert_allclose(T[:3, 3], [0.456665, 0.001350, 0.433724], atol=5e-7)
    np.testing.assert_allclose(T[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-9)


def test_fk_home_written_in_signed_angles_is_the_same_pose(kin):
    a = kin.fk(np.deg2rad([0, 15, 180, 230, 0, 55, 90]))
    b = kin.fk(np.deg2rad([0, 15, -180, -130, 0, 55, 90]))
    np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_fk_matches_independent_chains(kin, seed):
    q = np.random.default_rng(seed).uniform(-2.0, 2.0, 7)
    T = kin.fk(q)[0]
    np.testing.assert_allclose(T, urdf_chain_numpy(q), atol=1e-12)
    T_dh = dh_chain(q)
    np.testing.assert_allclose(T[:3, :3], T_dh[:3, :3], atol=1e-12)
    # the DH table rounds each d to 0.1 mm and drops the 0.175 mm wrist offsets: the position gap is
    # bounded by the sum of those length changes (GEN3.md measured <= 3.2e-4 m at its configurations)
    assert np.linalg.norm(T[:3, 3] - T_dh[:3, 3]) <= DH_ROUNDING_BOUND_M


def test_fk_batched_equals_single(kin):
    q = np.random.default_rng(7).uniform(-2, 2, (5, 7))
    batch = kin.fk(q)
    for i in range(5):
        np.testing.assert_allclose(batch[i], kin.fk(q[i])[0], atol=1e-14)


def test_link_origins_include_base_and_end(kin):
    q = np.random.default_rng(3).uniform(-1, 1, (2, 7))
    origins = kin.link_origins(q)
    assert origins.shape == (2, 9, 3)
    np.testing.assert_allclose(origins[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(origins[:, -1], kin.fk(q)[:, :3, 3], atol=1e-14)


def test_jacobian_matches_finite_differences(kin):
    q = np.random.default_rng(11).uniform(-1.5, 1.5, 7)
    J = kin.jacobian(q)[0]
    h = 1e-6
    T0 = kin.fk(q)[0]
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        Tp, Tm = kin.fk(q + dq)[0], kin.fk(q - dq)[0]
        np.testing.assert_allclose(J[:3, j], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-7)
        dR = Tp[:3, :3] @ T0[:3, :3].T  # base-frame angular velocity
        omega = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * h)
        np.testing.assert_allclose(J[3:, j], omega, atol=1e-6)


def test_bad_joint_vector_is_typed_error(kin):
    from nbs_edge.errors import DataError

    with pytest.raises(DataError, match="shape"):
        kin.fk(np.zeros(6))
    with pytest.raises(DataError, match="NaN"):
        kin.fk(np.full(7, np.nan))


def test_limits_and_speeds_from_urdf(kin):
    np.testing.assert_allclose(kin.joint_limits[[1, 3, 5], 1], [2.24, 2.57, 2.09])
    np.testing.assert_allclose(kin.joint_limits[[0, 2, 4, 6], 1], 2 * PI)
    np.testing.assert_allclose(kin.joint_limits[:, 0], -kin.joint_limits[:, 1])
    np.testing.assert_allclose(kin.max_joint_speed, [1.3963] * 4 + [1.2218] * 3)
