"""Hardware abstraction layer: device Protocols, reading dataclasses, the rig and its ground truth, errors."""

from nbs_edge.hal.errors import *  # noqa: F403
from nbs_edge.hal.errors import __all__ as _errors_all
from nbs_edge.hal.interfaces import Arm, Device, RgbdCamera, SafetyIO, TactileSensor
from nbs_edge.hal.probe import ProbeResult
from nbs_edge.hal.readings import (
    ArmMode,
    ArmState,
    Provenance,
    RgbdFrame,
    SafetyEvent,
    SafetyEventKind,
    TactileFrame,
)
from nbs_edge.hal.rig import Rig
from nbs_edge.hal.truth import GroundTruth, HeldOutView, NoTruth, PriorModels, TouchTruth

__all__ = [
    *_errors_all,
    "Arm",
    "ArmMode",
    "ArmState",
    "Device",
    "GroundTruth",
    "HeldOutView",
    "NoTruth",
    "PriorModels",
    "ProbeResult",
    "Provenance",
    "RgbdCamera",
    "RgbdFrame",
    "Rig",
    "SafetyEvent",
    "SafetyEventKind",
    "SafetyIO",
    "TactileFrame",
    "TactileSensor",
    "TouchTruth",
]
