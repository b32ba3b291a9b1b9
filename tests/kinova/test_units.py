"""Wire units: degree wrapping, the Euler convention (against scipy and GEN3.md's Home pose)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nbs_edge.drivers.kinova import units


def test_joint_wrapping():
    q = np.array([0.0, -math.pi / 2, math.pi, 3 * math.pi, -1e-12, 2 * math.pi, -2.2689])
    deg = units.rad_to_wire_deg(q)
    assert np.all((deg >= 0) & (deg < 360))
    assert np.allclose(deg[:3], [0, 270, 180]) and np.isclose(deg[6], 230.0, atol=1e-3)
    back = units.wire_deg_to_rad(deg)
    assert np.all((back > -math.pi) & (back <= math.pi + 1e-12))
    assert np.allclose(np.cos(back), np.cos(q)) and np.allclose(np.sin(back), np.sin(q))
    assert np.isclose(units.wire_deg_to_rad([230.0])[0], math.radians(-130.0))


@pytest.mark.parametrize("seed", range(5))
def test_euler_matches_scipy_extrinsic_xyz(seed):
    rng = np.random.default_rng(seed)
    for _ in range(50):
        ang = rng.uniform([-180, -89, -180], [180, 89, 180])
        R_ref = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
        assert np.allclose(units.euler_xyz_deg_to_matrix(*ang), R_ref, atol=1e-12)
        assert np.allclose(units.matrix_to_euler_xyz_deg(R_ref), ang, atol=1e-9)


def test_gimbal_lock_round_trips_the_rotation():
    for ty in (90.0, -90.0):
        R = units.euler_xyz_deg_to_matrix(30.0, ty, 0.0)
        tx, ty2, tz = units.matrix_to_euler_xyz_deg(R)
        assert np.isclose(ty2, ty) and tz == 0.0
        assert np.allclose(units.euler_xyz_deg_to_matrix(tx, ty2, tz), R, atol=1e-9)


def test_home_pose_reads_as_90_0_90():
    # GEN3.md: Home R = [[0,0,1],[1,0,0],[0,1,0]] is theta = (90, 0, 90) deg if Kortex uses extrinsic XYZ
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    assert np.allclose(units.matrix_to_euler_xyz_deg(R), (90.0, 0.0, 90.0), atol=1e-9)
    T = units.wire_pose_to_matrix(0.456665, 0.001350, 0.433724, 90.0, 0.0, 90.0)
    assert np.allclose(T[:3, :3], R, atol=1e-12) and np.allclose(units.matrix_to_wire_pose(T)[3:], (90, 0, 90))
