"""Backends by name: config ``type`` strings map to lazily imported implementation classes.

This is the only module under ``nbs_edge/`` that names ``drivers`` or ``sims``. A backend class
provides::

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict) -> Self   # context is shared by one device set
    @classmethod
    def probe(cls) -> ProbeResult                                   # optional: SDK present, devices found

Sim and replay backends use ``context`` to share one world or one recording between the camera,
the arm and the tactile sensor of a run.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Literal

from nbs_edge.errors import ConfigError, DeviceUnavailableError, MissingExtraError

Kind = Literal["camera", "tactile", "arm", "safety"]


@dataclass(frozen=True)
class Backend:
    kind: Kind
    type: str
    target: str  # "module:Class"
    description: str
    sdk: str | None = None  # top-level import name of the vendor SDK
    extra: str | None = None  # nbs-edge extra that installs it
    real: bool = False  # a physical-device driver (as opposed to a twin)


@dataclass
class ProbeResult:
    usable: bool
    reason: str = ""
    devices: list[str] = field(default_factory=list)


BACKENDS: list[Backend] = [
    Backend("camera", "sim", "nbs_edge.sims.devices:SimCamera", "live-rendered RGB-D twin"),
    Backend("camera", "mcap_replay", "nbs_edge.sims.replay:McapReplayCamera", "RGB-D replay of a recorded session"),
    Backend("camera", "oakd", "nbs_edge.drivers.oakd:OakDCamera", "Luxonis OAK-D (depthai)", "depthai", "oakd", True),
    Backend("camera", "realsense", "nbs_edge.drivers.realsense:RealSenseCamera", "Intel RealSense",
            "pyrealsense2", "realsense", True),
    Backend("tactile", "sim", "nbs_edge.sims.devices:SimTactile", "DenseTact-like tactile twin"),
    Backend("tactile", "mcap_replay", "nbs_edge.sims.replay:McapReplayTactile", "tactile replay"),
    Backend("tactile", "densetact", "nbs_edge.drivers.densetact:DenseTactSensor", "DenseTact USB camera (V4L2)",
            "cv2", None, True),
    Backend("arm", "sim", "nbs_edge.sims.devices:SimArm", "kinematic Gen3 twin"),
    Backend("arm", "mcap_replay", "nbs_edge.sims.replay:McapReplayArm", "arm replay over recorded poses"),
    Backend("arm", "kortex", "nbs_edge.drivers.kinova.arm:KortexArm", "Kinova Gen3 over Kortex TCP/UDP",
            None, None, True),
    Backend("safety", "sim", "nbs_edge.sims.safety_twin:TwinSafetyIO", "serial driver on a loopback e-stop box twin"),
    Backend("safety", "serial", "nbs_edge.drivers.safety_serial:SerialSafetyIO", "serial e-stop box (pyserial)",
            "serial", None, True),
]


def backends(kind: Kind | None = None) -> list[Backend]:
    return [b for b in BACKENDS if kind is None or b.kind == kind]


def find_backend(kind: Kind, type_: str) -> Backend:
    for b in BACKENDS:
        if b.kind == kind and b.type == type_:
            return b
    known = ", ".join(sorted(b.type for b in backends(kind)))
    raise ConfigError(f"{kind}.type: unknown backend '{type_}'; known: {known}")


def load_class(backend: Backend) -> type:
    """Import the backend's class; a missing vendor SDK raises MissingExtraError naming the extra."""
    module_name, _, cls_name = backend.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if backend.sdk and exc.name and exc.name.split(".")[0] == backend.sdk:
            raise MissingExtraError(f"{backend.kind} backend '{backend.type}'", backend.sdk,
                                    backend.extra or "dev") from exc
        if exc.name and module_name.startswith(exc.name):
            raise DeviceUnavailableError(f"{backend.kind} backend '{backend.type}' is not available in this build "
                                         f"({module_name} missing)") from exc
        raise
    return getattr(module, cls_name)


def create(kind: Kind, cfg: Any, context: dict[str, Any] | None = None) -> Any:
    """Construct the backend that ``cfg.<kind>.type`` names (not yet connected)."""
    section = getattr(cfg, kind)
    backend = find_backend(kind, section.type)
    cls = load_class(backend)
    return cls.from_config(cfg, context if context is not None else {})


def probe(backend: Backend) -> ProbeResult:
    """Whether the backend can be used here, and which devices it detects."""
    try:
        cls = load_class(backend)
    except (MissingExtraError, DeviceUnavailableError) as exc:
        return ProbeResult(False, str(exc))
    except Exception as exc:  # noqa: BLE001 - a broken SDK install is reported, not raised
        return ProbeResult(False, f"import failed: {type(exc).__name__}: {exc}")
    probe_fn = getattr(cls, "probe", None)
    if probe_fn is None:
        return ProbeResult(True, "twin (always available)" if not backend.real else "")
    try:
        return probe_fn()
    except Exception as exc:  # noqa: BLE001
        return ProbeResult(False, f"probe failed: {type(exc).__name__}: {exc}")


# runtime support of twins (prior-simulator truth, held-out views): by camera type
_SUPPORT = {"sim": "nbs_edge.sims.runtime_support:SimSupport",
            "mcap_replay": "nbs_edge.sims.runtime_support:ReplaySupport"}


def runtime_support(cfg: Any, context: dict[str, Any]) -> Any | None:
    """The twin's runtime support for ``cfg.camera.type``, or None for real devices."""
    target = _SUPPORT.get(cfg.camera.type)
    if target is None:
        return None
    module_name, _, cls_name = target.partition(":")
    return getattr(importlib.import_module(module_name), cls_name).from_config(cfg, context)


def sim_tool(name: str) -> Any:
    """A twin-side module (``nbs_edge.sims.<name>``) for the CLI's sim tools (capture, Kortex twin server)."""
    return importlib.import_module(f"nbs_edge.sims.{name}")

