"""Frozen reading dataclasses delivered by every device, real or twin.

Every reading carries provenance: ``device_id``, ``seq`` (per-device counter), ``t_device_ns``
(device clock, None when it has none) and ``t_host_ns`` (``time.monotonic_ns()`` at arrival).
Images are validated at construction and the offending field is named.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from nbs_edge.geometry import FisheyeCamera, PinholeCamera
from nbs_edge.hal.errors import DataError


@dataclass(frozen=True)
class Provenance:
    """Where and when a reading came from."""

    device_id: str
    seq: int
    t_host_ns: int
    t_device_ns: int | None = None

    @classmethod
    def now(cls, device_id: str, seq: int, t_device_ns: int | None = None) -> Provenance:
        return cls(device_id=device_id, seq=seq, t_host_ns=time.monotonic_ns(), t_device_ns=t_device_ns)

    def age_s(self) -> float:
        """Seconds since arrival on the host's monotonic clock."""
        return (time.monotonic_ns() - self.t_host_ns) * 1e-9


def _check_array(owner: str, name: str, arr: object, dtype: type, shape: tuple[int | None, ...]) -> None:
    if not isinstance(arr, np.ndarray):
        raise DataError(f"{owner}.{name}: expected a numpy array, got {type(arr).__name__}")
    if arr.dtype != np.dtype(dtype):
        raise DataError(f"{owner}.{name}: expected dtype {np.dtype(dtype)}, got {arr.dtype}")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)):
        want = "x".join("?" if s is None else str(s) for s in shape)
        raise DataError(f"{owner}.{name}: expected shape {want}, got {'x'.join(map(str, arr.shape))}")


def _check_pose(owner: str, name: str, T: np.ndarray | None) -> None:
    if T is None:
        return
    _check_array(owner, name, T, np.float64, (4, 4))
    if not np.all(np.isfinite(T)):
        raise DataError(f"{owner}.{name}: pose contains NaN or inf")


@dataclass(frozen=True, eq=False)
class RgbdFrame:
    """Colour uint8 (H, W, 3) RGB and depth float32 metres (H, W) registered to colour (0 = no reading).

    ``T_base_camera`` is the camera pose in the robot base frame when known (arm-mounted camera).
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: PinholeCamera
    provenance: Provenance
    T_base_camera: np.ndarray | None = None

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        _check_array("RgbdFrame", "color", self.color, np.uint8, (h, w, 3))
        _check_array("RgbdFrame", "depth", self.depth, np.float32, (h, w))
        if not np.all(np.isfinite(self.depth)):
            raise DataError("RgbdFrame.depth: contains NaN or inf (use 0 for no reading)")
        if np.any(self.depth < 0):
            raise DataError("RgbdFrame.depth: negative depth values")
        _check_pose("RgbdFrame", "T_base_camera", self.T_base_camera)


@dataclass(frozen=True, eq=False)
class TactileFrame:
    """Raw image of an optical tactile sensor, uint8 (H, W, 3) or (H, W), plus its calibration id."""

    image: np.ndarray
    calibration_id: str
    provenance: Provenance
    camera: FisheyeCamera | None = None
    T_base_sensor: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.image, np.ndarray) or self.image.dtype != np.uint8 or self.image.ndim not in (2, 3):
            got = getattr(self.image, "dtype", type(self.image).__name__), getattr(self.image, "shape", None)
            raise DataError(f"TactileFrame.image: expected uint8 HxW or HxWx3, got {got}")
        if self.image.ndim == 3 and self.image.shape[2] != 3:
            raise DataError(f"TactileFrame.image: expected 3 channels, got {self.image.shape[2]}")
        _check_pose("TactileFrame", "T_base_sensor", self.T_base_sensor)


class ArmMode(StrEnum):
    """Coarse arm state, common to every arm backend."""

    IDLE = "idle"
    MOVING = "moving"
    FAULT = "fault"
    ESTOP = "estop"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True, eq=False)
class ArmState:
    """Joint positions (rad, (n,)), TCP pose T_base_tcp (4, 4), fault flags and mode."""

    joint_positions: np.ndarray
    T_base_tcp: np.ndarray
    mode: ArmMode
    provenance: Provenance
    faults: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        _check_array("ArmState", "joint_positions", self.joint_positions, np.float64, (None,))
        if not np.all(np.isfinite(self.joint_positions)):
            raise DataError("ArmState.joint_positions: contains NaN or inf")
        _check_pose("ArmState", "T_base_tcp", self.T_base_tcp)

    @property
    def in_fault(self) -> bool:
        return self.mode in (ArmMode.FAULT, ArmMode.ESTOP) or bool(self.faults)


class SafetyEventKind(StrEnum):
    ESTOP_PRESSED = "estop_pressed"
    ESTOP_RELEASED = "estop_released"
    BUTTON = "button"
    HEARTBEAT_LOST = "heartbeat_lost"


@dataclass(frozen=True)
class SafetyEvent:
    """An event from the safety I/O box."""

    kind: SafetyEventKind
    provenance: Provenance
    detail: str = ""


__all__ = [
    "ArmMode",
    "ArmState",
    "Provenance",
    "RgbdFrame",
    "SafetyEvent",
    "SafetyEventKind",
    "TactileFrame",
]
