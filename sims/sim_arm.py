"""SimArm: a kinematic Kinova Gen3 twin (FK/IK from ``nbs_edge.planning.kinematics``).

- Joint limits: those of :class:`Gen3Kinematics` (GEN3.md, ROS 1 URDF; continuous joints +-2 pi).
  Targets outside them, TCP targets outside ``arm.workspace`` and IK failures raise
  DeviceOperationError before anything moves.
- Timing: a synchronised joint move on a cubic (smooth-step) profile whose peak joint speed is
  min(Gen3 URDF speed, ``arm.max_joint_speed_rad_s``) * ``sim.move_speed_scale``; its duration
  is 1.5 * max_j |dq_j| / v_j. With ``sim.realtime_moves`` the move takes that long and publishes
  intermediate states at ``sim.state_rate_hz``; otherwise it completes at once (fast tests), but a
  move longer than its ``timeout`` still stops where the profile is at ``timeout`` and raises
  DeviceTimeoutError.
- ``move_linear``: the TCP on a straight line (orientation slerped) at a constant ``speed_m_s``
  (at most ``arm.max_cartesian_speed_m_s``; a pure rotation at ``LINEAR_ANGULAR_SPEED``). The
  target, then the line sampled every 2.5 mm / degree, are solved by IK seeded at the current
  joints before anything moves (joints interpolated linearly between samples: the TCP stays within
  ~0.1 mm of the line); an unreachable sample or a joint jump between samples (an IK branch change)
  refuses the move. It always runs in real time, even with ``sim.realtime_moves`` off, so that a
  contact monitor can stop it part-way.
- ``stop()`` halts a move where it is (the move raises DeviceOperationError), also one still being
  planned (IK); ``emergency_stop()`` also latches ESTOP: moves raise ArmFaultError until ``clear_faults()``.
- Fault injection (supervisor HIL tests): :meth:`fail_next_move` refuses the next move;
  :meth:`fault_during_next_move` raises a fault part-way through it (the arm stops there, FAULT
  latches until ``clear_faults()``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig, WorkspaceBox
from nbs_edge.errors import ArmFaultError, DataError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
from nbs_edge.sims.renderer import check_pose
from nbs_edge.sims.world import SimWorld

KIN_CONTEXT_KEY = "gen3_kinematics"
HOME_Q = np.deg2rad([0.0, 15.0, 180.0, -130.0, 0.0, 55.0, 90.0])  # Kinova "Home" (230 deg = -130 deg)
LINE_STEP_M = 2.5e-3  # a straight move is solved by IK at least every 2.5 mm ...
LINE_STEP_RAD = math.radians(1.0)  # ... and every degree of rotation
LINE_MAX_JOINT_STEP_RAD = 0.1  # a larger joint change between neighbouring samples: IK changed branch
LINEAR_ANGULAR_SPEED = 0.5  # rad/s of a straight move that only turns the TCP


def smooth_step(s: float) -> float:
    """Cubic 3 s^2 - 2 s^3 on [0, 1]: zero speed at both ends, peak 1.5x the mean."""
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def line_poses(T0: np.ndarray, T1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses [K, 4, 4] at fractions s [K] of the straight line T0 -> T1 (translation linear, rotation slerped)."""
    rotvec = matrix_to_axis_angle(T0[:3, :3].T @ T1[:3, :3])
    out = np.tile(np.eye(4), (len(s), 1, 1))
    for k, sk in enumerate(s):
        out[k, :3, :3] = T0[:3, :3] @ axis_angle_to_matrix(sk * rotvec)
        out[k, :3, 3] = (1 - sk) * T0[:3, 3] + sk * T1[:3, 3]
    return out


class _MoveAborted(Exception):
    pass


class SimArm(DeviceBase):
    kind = "arm"

    def __init__(self, world: SimWorld, kinematics: Any, device_id: str = "arm0", *, realtime: bool = True,
                 speed_scale: float = 1.0, max_joint_speed: float | None = None, state_rate_hz: float = 50.0,
                 workspace: WorkspaceBox | None = None, q_start: np.ndarray | None = None,
                 max_cartesian_speed: float = 0.25) -> None:
        super().__init__(device_id)
        self.world = world
        self.kin = kinematics
        self.realtime = realtime
        self.state_rate_hz = state_rate_hz
        speeds = np.asarray(kinematics.max_joint_speed, dtype=np.float64)
        if max_joint_speed is not None:
            speeds = np.minimum(speeds, max_joint_speed)
        self.joint_speed = speeds * speed_scale  # [7] rad/s peak
        self.workspace = workspace or WorkspaceBox()
        self.max_cartesian_speed = float(max_cartesian_speed)
        self._buffer: ReadingBuffer[ArmState] = ReadingBuffer(device_id)
        self._seq = 0
        self._mode = ArmMode.IDLE
        self._faults: tuple[str, ...] = ()
        self._moving = False
        self._abort: str | None = None  # "stop" | "estop" while a move is being aborted
        self._stops = 0  # stop() / emergency_stop() calls: one while a move is being planned cancels it
        self._fail_next: str | None = None
        self._fault_at: tuple[float, str] | None = None
        self._task: asyncio.Task[None] | None = None
        self._q = self._initial_q(q_start)
        self._sync_world()

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimArm:
        world = SimWorld.shared(cfg, context)
        kin = context.get(KIN_CONTEXT_KEY)
        if kin is None:
            from nbs_edge.planning.kinematics import Gen3Kinematics

            kin = context[KIN_CONTEXT_KEY] = Gen3Kinematics(cfg.planning)  # leaves torch's thread count alone
        return cls(world, kin, cfg.arm.id, realtime=cfg.sim.realtime_moves, speed_scale=cfg.sim.move_speed_scale,
                   max_joint_speed=cfg.arm.max_joint_speed_rad_s, state_rate_hz=cfg.sim.state_rate_hz,
                   workspace=cfg.arm.workspace, max_cartesian_speed=cfg.arm.max_cartesian_speed_m_s)

    def _initial_q(self, q_start: np.ndarray | None) -> np.ndarray:
        """The given start, else IK of the world's start TCP pose, else Kinova Home."""
        if q_start is not None:
            q = np.asarray(q_start, dtype=np.float64).reshape(7)
            if not self.kin.within_limits(q[None])[0]:
                raise DataError(f"arm '{self.device_id}': start configuration outside the joint limits")
            return q
        res = self.kin.ik(self.world.T_base_tcp[None], q_seed=HOME_Q[None])
        return res.q[0].copy() if bool(res.feasible[0]) else HOME_Q.copy()

    # ------------------------------------------------------------------ state

    @property
    def dof(self) -> int:
        return 7

    @property
    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    def _sync_world(self) -> np.ndarray:
        T = self.kin.fk(self._q[None])[0]
        self.world.set_tcp_pose(T)
        return T

    def _make_state(self) -> ArmState:
        state = ArmState(self._q.copy(), self.world.T_base_tcp, self._mode, Provenance.now(self.device_id, self._seq),
                         self._faults)
        self._seq += 1
        return state

    def _publish(self) -> ArmState:
        state = self._make_state()
        self._buffer.publish(state)
        return state

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._publish()
        self._task = asyncio.create_task(self._feedback(), name=f"sim-arm:{self.device_id}")

    async def _close(self) -> None:
        if self._moving:
            self._abort = "stop"
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _feedback(self) -> None:
        period = 1.0 / self.state_rate_hz
        while True:
            await asyncio.sleep(period)
            if not self._moving:  # a realtime move publishes its own intermediate states
                self._publish()

    async def read(self, timeout: float) -> ArmState:
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> ArmState:
        self._require_connected()
        return self._buffer.latest(max_age)

    async def state(self) -> ArmState:
        self._require_connected()
        return self._publish()

    # ------------------------------------------------------------------ fault injection

    def fail_next_move(self, reason: str = "injected failure") -> None:
        """The next move_* raises DeviceOperationError(reason) without moving."""
        self._fail_next = reason

    def fault_during_next_move(self, at_fraction: float = 0.5, fault: str = "injected fault") -> None:
        """The next move stops at ``at_fraction`` of its duration with FAULT latched (ArmFaultError)."""
        if not 0.0 <= at_fraction <= 1.0:
            raise DataError(f"fault_during_next_move: at_fraction must be in [0, 1], got {at_fraction}")
        self._fault_at = (at_fraction, fault)

    # ------------------------------------------------------------------ motion

    def _check_can_move(self) -> int:
        """Refuse a move now (fault latched, move running, injected failure); else the stop count to pass on."""
        self._require_connected()
        if self._mode in (ArmMode.ESTOP, ArmMode.FAULT):
            raise ArmFaultError(f"arm '{self.device_id}': {self._mode} latched ({', '.join(self._faults) or 'no detail'}); "
                                "call clear_faults() first")
        if self._moving:
            raise DeviceOperationError(f"arm '{self.device_id}': a move is already in progress")
        if self._fail_next is not None:
            reason, self._fail_next = self._fail_next, None
            raise DeviceOperationError(f"arm '{self.device_id}': move refused: {reason}")
        return self._stops

    def _check_workspace(self, T_base_tcp: np.ndarray) -> None:
        p = T_base_tcp[:3, 3]
        lo, hi = np.asarray(self.workspace.min_xyz), np.asarray(self.workspace.max_xyz)
        if np.any(p < lo) or np.any(p > hi):
            raise DeviceOperationError(f"arm '{self.device_id}': target TCP {np.round(p, 4).tolist()} is outside the "
                                       f"workspace box {lo.tolist()}..{hi.tolist()}")

    async def move_joints(self, q: np.ndarray, timeout: float) -> ArmState:
        """Move to joint positions ``q`` (7,) rad within ``timeout`` s."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise DataError(f"arm '{self.device_id}': joint target must be 7 finite values, got shape {q.shape}")
        stops = self._check_can_move()
        if not self.kin.within_limits(q[None])[0]:
            lo, hi = self.kin.joint_limits[:, 0], self.kin.joint_limits[:, 1]
            bad = [i + 1 for i in range(7) if not lo[i] <= q[i] <= hi[i]]
            raise DeviceOperationError(f"arm '{self.device_id}': joint target outside the limits (joints {bad})")
        self._check_workspace(self.kin.fk(q[None])[0])
        return await self._execute_joint(q, timeout, stops)

    async def move_to_pose(self, T_base_tcp: np.ndarray, timeout: float) -> ArmState:
        """Move the TCP (end_effector_link) to ``T_base_tcp`` (4, 4) via IK seeded at the current joints."""
        T = check_pose(T_base_tcp, f"arm '{self.device_id}': T_base_tcp")
        stops = self._check_can_move()
        self._check_workspace(T)
        return await self._execute_joint(await self._solve(T), timeout, stops)

    async def _solve(self, T: np.ndarray) -> np.ndarray:
        """IK of the TCP target seeded at the current joints: q [7], or DeviceOperationError (unreachable)."""
        res = await asyncio.to_thread(self.kin.ik, T[None], self._q[None])
        if not bool(res.feasible[0]):
            raise DeviceOperationError(
                f"arm '{self.device_id}': target {np.round(T[:3, 3], 4).tolist()} is unreachable "
                f"(best IK: {res.err_pos[0] * 1000:.1f} mm, {np.rad2deg(res.err_rot[0]):.2f} deg off)")
        return res.q[0]

    def move_duration(self, q_target: np.ndarray) -> float:
        """Seconds the move from the current joints to ``q_target`` takes (see module docstring)."""
        return float(1.5 * np.max(np.abs(np.asarray(q_target) - self._q) / self.joint_speed))

    async def move_linear(self, T_base_tcp: np.ndarray, speed_m_s: float, timeout: float) -> ArmState:
        """Move the TCP on a straight line to ``T_base_tcp`` at ``speed_m_s`` (see the module docstring)."""
        T = check_pose(T_base_tcp, f"arm '{self.device_id}': T_base_tcp")
        speed = float(speed_m_s)
        if not (math.isfinite(speed) and 0 < speed <= self.max_cartesian_speed + 1e-12):
            raise DeviceOperationError(f"arm '{self.device_id}': Cartesian speed {speed_m_s} m/s outside "
                                       f"(0, {self.max_cartesian_speed}] m/s; not moving")
        stops = self._check_can_move()
        self._check_workspace(T)
        await self._solve(T)  # an unreachable end is refused before the line is sampled
        T0 = self.kin.fk(self._q[None])[0]
        dist = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
        angle = float(np.linalg.norm(matrix_to_axis_angle(T0[:3, :3].T @ T[:3, :3])))
        k = max(1, math.ceil(dist / LINE_STEP_M), math.ceil(angle / LINE_STEP_RAD))
        s = np.linspace(0.0, 1.0, k + 1)
        res = await asyncio.to_thread(self.kin.ik, line_poses(T0, T, s[1:]), self._q[None])
        bad = np.nonzero(~res.feasible)[0]
        if len(bad):
            raise DeviceOperationError(f"arm '{self.device_id}': the straight line to {np.round(T[:3, 3], 4).tolist()} "
                                       f"leaves the reachable set {s[bad[0] + 1] * dist * 1e3:.1f} mm along; not moving")
        q_path = np.concatenate([self._q[None], res.q])  # [k + 1, 7]
        jump = np.max(np.abs(np.diff(q_path, axis=0)))
        if jump > LINE_MAX_JOINT_STEP_RAD:
            raise DeviceOperationError(f"arm '{self.device_id}': no continuous joint path along the straight line "
                                       f"(a {jump:.2f} rad jump between samples); not moving")
        duration = max(dist / speed, angle / LINEAR_ANGULAR_SPEED)

        def at(t: float) -> np.ndarray:
            u = min(max(t / duration, 0.0), 1.0) if duration > 0 else 1.0
            return np.array([np.interp(u, s, q_path[:, j]) for j in range(7)])

        return await self._execute(at, duration, timeout, q_path[-1], True, stops)

    async def _execute_joint(self, q_target: np.ndarray, timeout: float, stops: int) -> ArmState:
        q0 = self._q.copy()
        dq = q_target - q0
        duration = self.move_duration(q_target)
        return await self._execute(lambda t: q0 + smooth_step(t / duration if duration > 0 else 1.0) * dq,
                                   duration, timeout, q_target, self.realtime, stops)

    async def _execute(self, at: Callable[[float], np.ndarray], duration: float, timeout: float,
                       q_target: np.ndarray, realtime: bool, stops: int) -> ArmState:
        """Run the joint profile ``at(t)`` (t in s, 0..duration) with timeouts, aborts and injected faults;
        a stop since ``stops`` was counted (while the move was planned) cancels it before it starts."""
        if self._stops != stops:
            if self._mode == ArmMode.ESTOP:
                raise ArmFaultError(f"arm '{self.device_id}': emergency stop before the move started")
            raise DeviceOperationError(f"arm '{self.device_id}': move stopped before it started")
        fault, self._fault_at = self._fault_at, None
        end_s = min(duration, timeout)  # profile time at which the move ends
        if fault is not None:
            end_s = min(end_s, fault[0] * duration)
        self._moving = True
        self._mode = ArmMode.MOVING
        self._abort = None
        try:
            if realtime and duration > 0:
                await self._run_realtime(at, end_s)
            else:
                self._set_q(at(end_s))
        except _MoveAborted:
            kind = self._abort
            self._mode = ArmMode.ESTOP if kind == "estop" else ArmMode.IDLE
            if kind == "estop":
                self._faults = ("emergency stop",)
                self._publish()
                raise ArmFaultError(f"arm '{self.device_id}': emergency stop during move") from None
            self._publish()
            raise DeviceOperationError(f"arm '{self.device_id}': move stopped before reaching the target") from None
        finally:
            self._moving = False
            self._abort = None
        if fault is not None and fault[0] * duration <= min(duration, timeout):
            self._mode = ArmMode.FAULT
            self._faults = (fault[1],)
            self._publish()
            raise ArmFaultError(f"arm '{self.device_id}': fault during move: {fault[1]}")
        self._mode = ArmMode.IDLE
        if duration > timeout:
            self._publish()
            raise DeviceTimeoutError(f"arm '{self.device_id}': move needs {duration:.2f} s, timeout {timeout:.2f} s; "
                                     "stopped on the way")
        self._set_q(q_target)
        return self._publish()

    async def _run_realtime(self, at: Callable[[float], np.ndarray], end_s: float) -> None:
        period = 1.0 / self.state_rate_hz
        t0 = time.monotonic()
        while True:
            if self._abort is not None:
                raise _MoveAborted
            t = time.monotonic() - t0
            done = t >= end_s
            self._set_q(at(min(t, end_s)))
            self._publish()
            if done:
                return
            await asyncio.sleep(min(period, max(end_s - t, 0.0)))

    def _set_q(self, q: np.ndarray) -> None:
        self._q = np.asarray(q, dtype=np.float64).copy()
        self._sync_world()

    async def stop(self) -> None:
        """Halt a move where it is, or cancel one being planned (no latch)."""
        self._require_connected()
        self._stops += 1
        if self._moving:
            self._abort = "stop"
        await asyncio.sleep(0)

    async def emergency_stop(self) -> None:
        """Halt now and latch ESTOP until clear_faults()."""
        self._require_connected()
        self._stops += 1
        if self._moving:
            self._abort = "estop"
        self._mode = ArmMode.ESTOP
        self._faults = ("emergency stop",)
        self._publish()
        await asyncio.sleep(0)

    async def clear_faults(self) -> None:
        self._require_connected()
        if self._moving:
            raise DeviceOperationError(f"arm '{self.device_id}': cannot clear faults during a move")
        self._mode = ArmMode.IDLE
        self._faults = ()
        self._publish()
