"""Hardware abstraction layer: device Protocols, reading dataclasses and the error tree."""

from nbs_edge.hal.errors import *  # noqa: F403
from nbs_edge.hal.errors import __all__ as _errors_all
from nbs_edge.hal.interfaces import Arm, Device, RgbdCamera, SafetyIO, TactileSensor
from nbs_edge.hal.readings import (
    ArmMode,
    ArmState,
    Provenance,
    RgbdFrame,
    SafetyEvent,
    SafetyEventKind,
    TactileFrame,
)

__all__ = [
    *_errors_all,
    "Arm",
    "ArmMode",
    "ArmState",
    "Device",
    "Provenance",
    "RgbdCamera",
    "RgbdFrame",
    "SafetyEvent",
    "SafetyEventKind",
    "SafetyIO",
    "TactileFrame",
    "TactileSensor",
]
