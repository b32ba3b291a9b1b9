"""Unit conversion at the Kortex wire boundary (and nowhere else): radians <-> degrees, Euler poses.

Wire: joint angles in degrees, in [0, 360) as Kortex reports them; poses x/y/z metres plus
theta_x/y/z degrees. We read theta as **extrinsic XYZ** (R = Rz(theta_z) Ry(theta_y) Rx(theta_x)), as
GEN3.md suggests; pinned here against the twin's ComputeForwardKinematics (which converts with scipy)
and against GEN3.md's Home pose, but **unconfirmed on hardware**: check once with
GetMeasuredCartesianPose against our FK on the real arm.
"""

from __future__ import annotations

import math

import numpy as np


def rad_to_wire_deg(q: np.ndarray) -> np.ndarray:
    """Joint angles rad [n] -> degrees wrapped to [0, 360)."""
    deg = np.degrees(np.asarray(q, dtype=np.float64)) % 360.0
    return np.where(deg >= 360.0, 0.0, deg)


def wire_deg_to_rad(deg: np.ndarray) -> np.ndarray:
    """Joint angles in degrees (any range, e.g. [0, 360)) -> rad wrapped to (-pi, pi]."""
    q = np.radians(np.asarray(deg, dtype=np.float64))
    return q - 2 * math.pi * np.ceil((q - math.pi) / (2 * math.pi))


def euler_xyz_deg_to_matrix(theta_x: float, theta_y: float, theta_z: float) -> np.ndarray:
    """Kortex theta_x/y/z (deg, extrinsic XYZ) -> R [3, 3] = Rz Ry Rx."""
    ax, ay, az = (math.radians(float(t)) for t in (theta_x, theta_y, theta_z))
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    return np.array([
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ])


def matrix_to_euler_xyz_deg(R: np.ndarray) -> tuple[float, float, float]:
    """R [3, 3] -> (theta_x, theta_y, theta_z) deg in [-180, 180], extrinsic XYZ; theta_z = 0 at gimbal lock."""
    R = np.asarray(R, dtype=np.float64)
    sy = -float(np.clip(R[2, 0], -1.0, 1.0))
    cy = math.hypot(R[2, 1], R[2, 2])
    if cy > 1e-9:
        ax = math.atan2(R[2, 1], R[2, 2])
        az = math.atan2(R[1, 0], R[0, 0])
    else:  # theta_y = +-90 deg: only theta_x - theta_z (or +) is defined
        ax, az = math.atan2(-R[1, 2], R[1, 1]), 0.0
    ay = math.atan2(sy, cy)
    return math.degrees(ax), math.degrees(ay), math.degrees(az)


def wire_pose_to_matrix(x: float, y: float, z: float, theta_x: float, theta_y: float,
                        theta_z: float) -> np.ndarray:
    """Kortex pose (m, deg) -> T_base_tcp [4, 4] float64."""
    T = np.eye(4)
    T[:3, :3] = euler_xyz_deg_to_matrix(theta_x, theta_y, theta_z)
    T[:3, 3] = (x, y, z)
    return T


def matrix_to_wire_pose(T: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """T_base_tcp [4, 4] -> (x, y, z m, theta_x, theta_y, theta_z deg)."""
    T = np.asarray(T, dtype=np.float64)
    tx, ty, tz = matrix_to_euler_xyz_deg(T[:3, :3])
    return float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), tx, ty, tz
