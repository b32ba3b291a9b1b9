"""McapReplayArm: the recorded arm states of a session as an arm (nearest-pose moves; see sims.replay)."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import ArmFaultError, DataError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.geometry import rotation_angle
from nbs_edge.hal.readings import ArmMode, ArmState
from nbs_edge.recording import topics
from nbs_edge.sims.replay_base import ReplayDevice, replay_path
from nbs_edge.sims.replay_session import ReplayOptions, ReplaySession

_ROT_WEIGHT_M_PER_RAD = 0.1  # nearest-pose score: translation distance + this * rotation angle


class McapReplayArm(ReplayDevice[ArmState]):
    """Arm over the recorded arm states: moves go to the nearest recorded pose (see module docstring)."""

    kind = "arm"

    def __init__(self, session: ReplaySession, device_id: str = "arm0", options: ReplayOptions | None = None,
                 pose_tolerance_m: float = 0.02, move_speed_m_s: float = 0.25, cyclic_rate_hz: float = 100.0) -> None:
        super().__init__(session, device_id, options or ReplayOptions())
        self.source_id = self._opts.source_id or device_id
        session.reader.require_topics([topics.arm_joint_states(self.source_id)])
        with session.lock:
            self._states = list(session.reader.arm_states(self.source_id))
        self._positions = np.stack([s.T_base_tcp[:3, 3] for s in self._states])  # [N, 3]
        self._joints = np.stack([s.joint_positions for s in self._states])  # [N, dof]
        self._times = np.array([s.provenance.t_host_ns for s in self._states], dtype=np.int64)
        self.pose_tolerance_m = pose_tolerance_m
        self._move_speed = self._opts.move_speed_m_s or move_speed_m_s
        self._period = 1.0 / cyclic_rate_hz
        self._index = 0
        self._following = True
        self._mode = ArmMode.IDLE
        self._faults: tuple[str, ...] = ()
        self._frozen_manual = False
        self._last_state: ArmState | None = None
        self._interrupt: asyncio.Event | None = None
        self._fast_next = 0

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> McapReplayArm:
        session = ReplaySession.shared(context, replay_path(cfg.arm, "arm"))
        return cls(session, cfg.arm.id, ReplayOptions.from_options(cfg.arm.options, "arm.options"),
                   cfg.arm.replay_pose_tolerance_m, cfg.arm.max_cartesian_speed_m_s, cfg.arm.cyclic_rate_hz)

    @classmethod
    def open(cls, path: str | Path, device_id: str = "arm0", context: dict[str, Any] | None = None,
             pose_tolerance_m: float = 0.02, **options: Any) -> McapReplayArm:
        return cls(ReplaySession.shared(context if context is not None else {}, path), device_id,
                   ReplayOptions(**options), pose_tolerance_m)

    @property
    def dof(self) -> int:
        return int(self._joints.shape[1])

    @property
    def recorded_states(self) -> list[ArmState]:
        return list(self._states)

    # ------------------------------------------------------------------ feedback

    def _on_open(self) -> None:
        self._index, self._following, self._fast_next = 0, True, 0
        self._mode, self._faults = ArmMode.IDLE, ()
        self._last_state = None
        self._interrupt = asyncio.Event()

    def freeze_feedback(self, frozen: bool = True) -> None:
        """Fault injection at run time: feedback stops (or resumes) updating."""
        self._frozen_manual = frozen

    def feedback_frozen(self) -> bool:
        t = self._opts.freeze_feedback_after_s
        return self._frozen_manual or (t is not None and self._connected and self._elapsed() >= t)

    def _current(self) -> ArmState:
        """The held (or, before the first move, the recorded-now) state with fresh provenance."""
        if self._following and not self._opts.as_fast_as_possible:
            rec_t = int(self._elapsed() * self._opts.speed * 1e9)
            span = int(self._times[-1] - self._times[0]) + 1
            if self._opts.loop:
                rec_t %= span
            i = int(np.searchsorted(self._times, self._times[0] + rec_t, side="right")) - 1
            self._index = min(max(i, 0), len(self._states) - 1)
        rec = self._states[self._index]
        return ArmState(rec.joint_positions.copy(), rec.T_base_tcp.copy(), self._mode,
                        self._provenance(int(self._times[self._index])), self._faults)

    def _sample(self) -> ArmState:
        """The state feedback reports now (the last one reported while feedback is frozen)."""
        frozen = self.feedback_frozen()
        if frozen and self._last_state is not None:
            return self._last_state
        state = self._current()
        self._last_state = state
        if not frozen:
            self._buffer.publish(state)
        return state

    async def _run_paced(self) -> None:
        while not self.link_lost():
            self._sample()
            await asyncio.sleep(self._period)

    async def read(self, timeout: float) -> ArmState:
        self._check_link()
        if self._opts.as_fast_as_possible and not self.feedback_frozen():
            if self._following:
                self._index = self._fast_next % len(self._states) if self._opts.loop else \
                    min(self._fast_next, len(self._states) - 1)
                self._fast_next += 1
            self._sample()
        return await self._wait_fresh(timeout)

    async def state(self) -> ArmState:
        self._check_link()
        return self._sample()

    # ------------------------------------------------------------------ motion

    def _check_can_move(self) -> None:
        self._check_link()
        if self._mode in (ArmMode.ESTOP, ArmMode.FAULT):
            raise ArmFaultError(f"arm '{self.device_id}': {self._mode} latched; call clear_faults() first")

    def nearest_pose(self, T_base_tcp: np.ndarray) -> tuple[int, float]:
        """(index of the recorded state nearest the target, its translation distance in m)."""
        T = np.asarray(T_base_tcp, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise DataError(f"arm '{self.device_id}': target pose must be a finite 4x4 matrix, got {T.shape}")
        d = np.linalg.norm(self._positions - T[:3, 3], axis=1)
        angles = np.array([rotation_angle(s.T_base_tcp[:3, :3].T @ T[:3, :3]) for s in self._states])
        score = np.where(d <= self.pose_tolerance_m, d + _ROT_WEIGHT_M_PER_RAD * angles, np.inf)
        if not np.isfinite(score).any():
            i = int(np.argmin(d))
            raise DeviceOperationError(
                f"arm '{self.device_id}': no recorded pose within {self.pose_tolerance_m:.3f} m of target "
                f"{np.round(T[:3, 3], 4).tolist()} (nearest {d[i]:.3f} m, recorded at {self._times[i]} ns in "
                f"{self._session.path})")
        i = int(np.argmin(score))
        return i, float(d[i])

    async def move_to_pose(self, T_base_tcp: np.ndarray, timeout: float) -> ArmState:
        """Go to the recorded pose nearest ``T_base_tcp`` (within the tolerance) and hold it there."""
        self._check_can_move()
        index, _ = self.nearest_pose(T_base_tcp)
        return await self._move_to(index, timeout)

    async def move_linear(self, T_base_tcp: np.ndarray, speed_m_s: float, timeout: float) -> ArmState:
        """Emulated: as :meth:`move_to_pose` (the recorded pose nearest the target, within the tolerance),
        taking distance / ``speed_m_s``; the recorded states between are not replayed. Speeds outside
        (0, ``arm.max_cartesian_speed_m_s``] are refused."""
        speed = float(speed_m_s)
        if not (math.isfinite(speed) and 0 < speed <= self._move_speed + 1e-12):
            raise DeviceOperationError(f"arm '{self.device_id}': Cartesian speed {speed_m_s} m/s outside "
                                       f"(0, {self._move_speed}] m/s; not moving")
        self._check_can_move()
        index, _ = self.nearest_pose(T_base_tcp)
        cap, self._move_speed = self._move_speed, speed
        try:
            return await self._move_to(index, timeout)
        finally:
            self._move_speed = cap

    async def move_joints(self, q: np.ndarray, timeout: float) -> ArmState:
        """Go to the recorded joint configuration nearest ``q`` (max per-joint distance within tolerance)."""
        self._check_can_move()
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.dof,) or not np.all(np.isfinite(q)):
            raise DataError(f"arm '{self.device_id}': joint target must be {self.dof} finite values, got {q.shape}")
        err = np.max(np.abs(self._joints - q), axis=1)
        i = int(np.argmin(err))
        if err[i] > self._opts.joint_tolerance_rad:
            raise DeviceOperationError(f"arm '{self.device_id}': no recorded joint configuration within "
                                       f"{self._opts.joint_tolerance_rad} rad of the target (nearest {err[i]:.3f} rad)")
        return await self._move_to(i, timeout)

    async def _move_to(self, index: int, timeout: float) -> ArmState:
        assert self._interrupt is not None
        start = self._current() if not self.feedback_frozen() else self._states[self._index]
        distance = float(np.linalg.norm(self._positions[index] - start.T_base_tcp[:3, 3]))
        duration = 0.0 if self._opts.as_fast_as_possible else distance / self._move_speed / self._opts.speed
        self._following = False
        self._mode = ArmMode.MOVING
        self._interrupt.clear()
        t0 = time.monotonic()
        try:
            await asyncio.wait_for(self._interrupt.wait(), min(duration, timeout))
        except TimeoutError:
            pass
        else:
            raise DeviceOperationError(f"arm '{self.device_id}': move interrupted ({self._mode})")
        finally:
            if self._mode == ArmMode.MOVING:
                self._mode = ArmMode.IDLE
        if duration > timeout:
            raise DeviceTimeoutError(f"arm '{self.device_id}': move needs {duration:.2f} s, timeout {timeout:.2f} s")
        self._index = index
        self._session.posed_t_ns = int(self._times[index])
        if self.feedback_frozen():  # the arm moved but feedback never confirms it
            await asyncio.sleep(max(0.0, timeout - (time.monotonic() - t0)))
            raise DeviceTimeoutError(f"arm '{self.device_id}': feedback frozen; move not confirmed within "
                                     f"{timeout:.2f} s")
        return self._sample()

    async def stop(self) -> None:
        self._require_connected()
        if self._interrupt is not None and self._mode == ArmMode.MOVING:
            self._mode = ArmMode.IDLE
            self._interrupt.set()

    async def emergency_stop(self) -> None:
        self._require_connected()
        self._mode, self._faults = ArmMode.ESTOP, ("emergency_stop",)
        if self._interrupt is not None:
            self._interrupt.set()

    async def clear_faults(self) -> None:
        self._require_connected()
        self._mode, self._faults = ArmMode.IDLE, ()
