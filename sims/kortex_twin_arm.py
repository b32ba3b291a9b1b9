"""The Kortex twin's arm: Gen3 kinematics, joint-space motions that take time, faults and e-stop.

Motions interpolate linearly in joint space from the configuration at start to the target; their
duration is set by the slowest joint at its speed limit (or the requested speed / duration). State is
evaluated on demand from the clock, so no tick task is needed. Poses are converted to Kortex's wire
Euler angles with scipy (extrinsic 'xyz'), independently of the client's own conversion.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from nbs_edge.planning.kinematics import CONTINUOUS, Gen3Kinematics, wrap_angles

HOME_DEG = (0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0)  # Kortex's factory Home as GEN3.md reports it
RETRACT_DEG = (0.0, 340.0, 180.0, 214.0, 0.0, 310.0, 90.0)  # the other stored action (twin's choice)
ZERO_DEG = (0.0,) * 7

_KIN: Gen3Kinematics | None = None


def shared_kinematics() -> Gen3Kinematics:
    """One Gen3Kinematics per process (building the chain costs ~1 s)."""
    global _KIN
    if _KIN is None:
        _KIN = Gen3Kinematics()  # leaves the process-wide torch thread count alone
    return _KIN


def deg_to_rad_wrapped(deg) -> np.ndarray:
    return wrap_angles(np.radians(np.asarray(deg, dtype=np.float64)))


def matrix_to_pose_deg(T: np.ndarray) -> tuple[float, ...]:
    """T [4, 4] -> (x, y, z, theta_x, theta_y, theta_z) with extrinsic-xyz Euler degrees (scipy)."""
    ang = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return (*(float(v) for v in T[:3, 3]), *(float(a) for a in ang))


def pose_deg_to_matrix(x: float, y: float, z: float, tx: float, ty: float, tz: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [tx, ty, tz], degrees=True).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


@dataclass
class Motion:
    q_start: np.ndarray  # [7] rad
    q_goal: np.ndarray  # [7] rad
    t_start: float
    duration: float
    session_id: int
    action_id: int

    def q_at(self, t: float) -> np.ndarray:
        s = 1.0 if self.duration <= 0 else min(1.0, max(0.0, (t - self.t_start) / self.duration))
        return self.q_start + s * (self.q_goal - self.q_start)

    def done(self, t: float) -> bool:
        return t >= self.t_start + self.duration


class TwinArm:
    """Joint state, motion, fault and e-stop of the simulated Gen3 (times from time.monotonic)."""

    def __init__(self, kinematics: Gen3Kinematics | None = None, q0_deg=HOME_DEG) -> None:
        self.kin = kinematics or shared_kinematics()
        self._q = deg_to_rad_wrapped(q0_deg)
        self.motion: Motion | None = None
        self.in_fault = False
        self.estopped = False
        self._pose_cache: tuple[bytes, tuple[float, ...]] | None = None

    # ------------------------------------------------------------------ state

    def q(self, t: float | None = None) -> np.ndarray:
        t = time.monotonic() if t is None else t
        if self.motion is not None:
            self._q = self.motion.q_at(t)
            if self.motion.done(t):
                self._q = self.motion.q_goal.copy()
        return self._q.copy()

    def velocity(self, t: float | None = None) -> np.ndarray:
        t = time.monotonic() if t is None else t
        m = self.motion
        if m is None or m.done(t) or m.duration <= 0:
            return np.zeros(7)
        return (m.q_goal - m.q_start) / m.duration

    def pose_deg(self, q: np.ndarray | None = None) -> tuple[float, ...]:
        q = self.q() if q is None else q
        key = np.round(q, 9).tobytes()
        if self._pose_cache is None or self._pose_cache[0] != key:
            self._pose_cache = (key, matrix_to_pose_deg(self.kin.fk(q)[0]))
        return self._pose_cache[1]

    @property
    def moving(self) -> bool:
        return self.motion is not None and not self.motion.done(time.monotonic())

    # ------------------------------------------------------------------ motion

    def limit_violations(self, q: np.ndarray) -> list[int]:
        """Indices (0-based) of joints outside their limits after wrapping."""
        lo, hi = self.kin.joint_limits[:, 0], self.kin.joint_limits[:, 1]
        return [i for i in range(7) if not CONTINUOUS[i] and not (lo[i] - 1e-9 <= q[i] <= hi[i] + 1e-9)]

    def plan_duration(self, q_goal: np.ndarray, speed_scale: np.ndarray | None = None) -> float:
        dq = np.abs(self._shortest_goal(self.q(), q_goal) - self.q())
        speed = self.kin.max_joint_speed if speed_scale is None else np.minimum(self.kin.max_joint_speed, speed_scale)
        return float(np.max(dq / speed))

    @staticmethod
    def _shortest_goal(q_now: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
        """The goal with continuous joints moved to the branch nearest q_now (they take the short way)."""
        goal = np.asarray(q_goal, dtype=np.float64).copy()
        for i in np.flatnonzero(CONTINUOUS):
            goal[i] = q_now[i] + math.remainder(goal[i] - q_now[i], 2 * math.pi)
        return goal

    def start(self, q_goal: np.ndarray, duration: float, session_id: int, action_id: int) -> Motion:
        now = time.monotonic()
        q_now = self.q(now)
        goal = self._shortest_goal(q_now, q_goal)
        self.motion = Motion(q_now, goal, now, max(0.0, duration), session_id, action_id)
        return self.motion

    def halt(self) -> Motion | None:
        """Freeze where the arm is now; returns the motion that was interrupted (None if none was running)."""
        now = time.monotonic()
        self._q = self.q(now)
        m, self.motion = self.motion, None
        return m if m is not None and not m.done(now) else None
