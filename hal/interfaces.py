"""Typed device interfaces. Every backend (real driver, sim twin, MCAP replay twin) implements one.

Reading modes: ``await read(timeout)`` waits for a reading newer than any returned before;
``latest(max_age)`` never blocks and raises StaleReadingError when none is younger than max_age.
Devices are async context managers; ``connect()``/``close()`` are idempotent.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import ArmState, RgbdFrame, SafetyEvent, TactileFrame


@runtime_checkable
class Device(Protocol):
    device_id: str

    @property
    def connected(self) -> bool: ...

    async def connect(self) -> None: ...

    async def close(self) -> None: ...

    async def __aenter__(self) -> Device: ...

    async def __aexit__(self, *exc: object) -> None: ...


@runtime_checkable
class RgbdCamera(Device, Protocol):
    """Colour + registered metric depth."""

    @property
    def intrinsics(self) -> PinholeCamera: ...

    async def read(self, timeout: float) -> RgbdFrame: ...

    def latest(self, max_age: float) -> RgbdFrame: ...


@runtime_checkable
class TactileSensor(Device, Protocol):
    """An optical tactile sensor (DenseTact): raw gel images."""

    async def read(self, timeout: float) -> TactileFrame: ...

    def latest(self, max_age: float) -> TactileFrame: ...


@runtime_checkable
class Arm(Device, Protocol):
    """A robot arm. Moves complete or raise (DeviceTimeoutError, DeviceOperationError); they never hang."""

    @property
    def dof(self) -> int: ...

    async def read(self, timeout: float) -> ArmState: ...

    def latest(self, max_age: float) -> ArmState: ...

    async def state(self) -> ArmState: ...

    async def move_to_pose(self, T_base_tcp: np.ndarray, timeout: float) -> ArmState: ...

    async def move_joints(self, q: np.ndarray, timeout: float) -> ArmState: ...

    async def move_linear(self, T_base_tcp: np.ndarray, speed_m_s: float, timeout: float) -> ArmState:
        """The TCP on a straight Cartesian line to ``T_base_tcp`` [4, 4] at ``speed_m_s`` (m/s).

        Refused before anything moves (DeviceOperationError) above the arm's Cartesian speed cap,
        outside the workspace box or when the line is unreachable; ``stop()`` halts it part-way (the
        call then raises DeviceOperationError); a move longer than ``timeout`` stops and raises
        DeviceTimeoutError.
        """
        ...

    async def stop(self) -> None: ...

    async def emergency_stop(self) -> None: ...

    async def clear_faults(self) -> None: ...


@runtime_checkable
class SafetyIO(Device, Protocol):
    """E-stop / trigger box: heartbeat out, events in."""

    @property
    def estopped(self) -> bool: ...

    async def read(self, timeout: float) -> SafetyEvent: ...

    def latest(self, max_age: float) -> SafetyEvent: ...


__all__ = ["Arm", "Device", "RgbdCamera", "SafetyIO", "TactileSensor"]
