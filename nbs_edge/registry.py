"""Backends by name: config ``type`` strings map to lazily imported implementation classes.

This is the only module under ``nbs_edge/`` that names ``drivers`` or ``sims``. A backend class
provides::

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict) -> Self   # context is shared by one rig
    @classmethod
    def probe(cls) -> ProbeResult                                   # optional: SDK present, devices found

and declares a pydantic options model (``Backend.options``, in a module that imports no vendor
SDK) that the config validates ``<section>.options`` against when it is loaded. Twins share one
world or one recording between the devices of a rig through ``context``. :func:`build_rig` makes
the whole :class:`~nbs_edge.hal.rig.Rig`, its ground truth chosen by the camera's backend.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

from nbs_edge.errors import ConfigError, DeviceUnavailableError, MissingExtraError
from nbs_edge.hal.probe import ProbeResult
from nbs_edge.hal.rig import Rig
from nbs_edge.hal.truth import NoTruth

Kind = Literal["camera", "tactile", "arm", "safety"]

NO_OPTIONS = "nbs_edge.config:NoOptions"
REPLAY_OPTIONS = "nbs_edge.sims.replay_session:ReplayOptions"
SIMS_SDK = "trimesh"  # the sim world's meshes and ray casting: the [sims] extra


@dataclass(frozen=True)
class Backend:
    kind: Kind
    type: str
    target: str  # "module:Class"
    description: str
    sdk: str | None = None  # top-level import name of the vendor SDK
    extra: str | None = None  # nbs-edge extra that installs it
    real: bool = False  # a physical-device driver (as opposed to a twin)
    options: str = NO_OPTIONS  # "module:Model" of its ``options`` (no vendor SDK imported there)


BACKENDS: list[Backend] = [
    Backend("camera", "sim", "nbs_edge.sims.devices:SimCamera", "live-rendered RGB-D twin", SIMS_SDK, "sims",
            options="nbs_edge.sims.options:SimCameraOptions"),
    Backend("camera", "mcap_replay", "nbs_edge.sims.replay:McapReplayCamera", "RGB-D replay of a recorded session",
            options=REPLAY_OPTIONS),
    Backend("camera", "oakd", "nbs_edge.drivers.oakd:OakDCamera", "Luxonis OAK-D (depthai)", "depthai", "oakd", True,
            "nbs_edge.drivers.oakd_pipeline:OakDOptions"),
    Backend("camera", "realsense", "nbs_edge.drivers.realsense:RealSenseCamera", "Intel RealSense",
            "pyrealsense2", "realsense", True, "nbs_edge.drivers.realsense:RealSenseOptions"),
    Backend("tactile", "sim", "nbs_edge.sims.devices:SimTactile", "DenseTact-like tactile twin", SIMS_SDK, "sims"),
    Backend("tactile", "mcap_replay", "nbs_edge.sims.replay:McapReplayTactile", "tactile replay",
            options=REPLAY_OPTIONS),
    Backend("tactile", "densetact", "nbs_edge.drivers.densetact:DenseTactSensor", "DenseTact USB camera (V4L2)",
            "cv2", None, True),
    Backend("arm", "sim", "nbs_edge.sims.devices:SimArm", "kinematic Gen3 twin", SIMS_SDK, "sims"),
    Backend("arm", "mcap_replay", "nbs_edge.sims.replay:McapReplayArm", "arm replay over recorded poses",
            options=REPLAY_OPTIONS),
    Backend("arm", "kortex", "nbs_edge.drivers.kinova.arm:KortexArm", "Kinova Gen3 over Kortex TCP/UDP",
            None, None, True, "nbs_edge.drivers.kinova.options:KortexOptions"),
    Backend("arm", "kortex_twin", "nbs_edge.sims.kortex_twin_backend:KortexTwinArm",
            "Kortex client on an in-process wire-exact Gen3 twin that moves the sim world", SIMS_SDK, "sims",
            options="nbs_edge.sims.options:KortexTwinOptions"),
    Backend("safety", "sim", "nbs_edge.sims.safety_twin:TwinSafetyIO", "serial driver on a loopback e-stop box twin"),
    Backend("safety", "serial", "nbs_edge.drivers.safety_serial:SerialSafetyIO", "serial e-stop box (pyserial)",
            "serial", None, True),
]

# the ground truth of a rig, by camera backend: the world the camera sees (others: NoTruth)
TRUTHS = {"sim": "nbs_edge.sims.truth:SimTruth", "mcap_replay": "nbs_edge.sims.truth:ReplayTruth"}

# CLI command groups that twins contribute (``nbs-edge sim ...``): name -> "module:typer app"
COMMAND_GROUPS = {"sim": "nbs_edge.sims.cli:app"}


def backends(kind: Kind | None = None) -> list[Backend]:
    return [b for b in BACKENDS if kind is None or b.kind == kind]


def find_backend(kind: Kind, type_: str) -> Backend:
    for b in BACKENDS:
        if b.kind == kind and b.type == type_:
            return b
    known = ", ".join(sorted(b.type for b in backends(kind)) + (["none"] if kind in ("tactile", "safety") else []))
    raise ConfigError(f"{kind}.type: unknown backend '{type_}'; known: {known}")


def _import_target(target: str) -> Any:
    module_name, _, name = target.partition(":")
    return getattr(importlib.import_module(module_name), name)


@contextlib.contextmanager
def vendor_output_to_stderr() -> Iterator[None]:
    """Send what native vendor code prints on file descriptor 1 (depthai's USB warning) to stderr while
    the block runs, so stdout carries only our output (``--json``)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no real stdout (captured by a test runner): nothing to guard
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def load_class(backend: Backend) -> type:
    """Import the backend's class; a missing vendor SDK raises MissingExtraError naming the extra."""
    module_name = backend.target.partition(":")[0]
    try:
        with vendor_output_to_stderr():
            return _import_target(backend.target)
    except ModuleNotFoundError as exc:
        if backend.sdk and exc.name and exc.name.split(".")[0] == backend.sdk:
            raise MissingExtraError(f"{backend.kind} backend '{backend.type}'", backend.sdk,
                                    backend.extra or "dev") from exc
        if exc.name and module_name.startswith(exc.name):
            raise DeviceUnavailableError(f"{backend.kind} backend '{backend.type}' is not available in this build "
                                         f"({module_name} missing)") from exc
        raise


def options_model(backend: Backend) -> type:
    """The pydantic model of the backend's ``options`` (its module imports no vendor SDK)."""
    return _import_target(backend.options)


def backend_options(kind: Kind, cfg: Any) -> Any:
    """``cfg.<kind>.options`` validated by its backend's model (ConfigError with dotted paths)."""
    from nbs_edge.config import validate_options

    section = getattr(cfg, kind)
    backend = find_backend(kind, section.type)
    return validate_options(options_model(backend), section.options, f"{kind}.options",
                            f"{kind} options of backend '{backend.type}'")


def create(kind: Kind, cfg: Any, context: dict[str, Any] | None = None) -> Any:
    """Construct the backend that ``cfg.<kind>.type`` names (not yet connected)."""
    section = getattr(cfg, kind)
    backend = find_backend(kind, section.type)
    cls = load_class(backend)
    return cls.from_config(cfg, context if context is not None else {})


def build_rig(cfg: Any, context: dict[str, Any] | None = None) -> Rig:
    """Every configured device (unconnected) and the rig's ground truth.

    Config errors and absent SDKs fail here, before anything connects or moves. ``context`` is the
    dict the twins of one rig share (one sim world, one recording); a fresh one by default.
    """
    ctx: dict[str, Any] = {} if context is None else context
    camera = create("camera", cfg, ctx)
    arm = create("arm", cfg, ctx)
    tactile = create("tactile", cfg, ctx) if cfg.tactile.type != "none" else None
    safety = create("safety", cfg, ctx) if cfg.safety.type != "none" else None
    target = TRUTHS.get(cfg.camera.type)
    try:
        truth = _import_target(target).from_config(cfg, ctx, camera) if target else NoTruth()
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == SIMS_SDK:
            raise MissingExtraError(f"the ground truth of camera '{cfg.camera.type}'", SIMS_SDK, "sims") from exc
        raise
    return Rig(camera, arm, tactile, safety, truth)


def command_groups() -> dict[str, Any]:
    """The typer apps that twins contribute to the CLI (``nbs-edge sim ...``), by group name."""
    return {name: _import_target(target) for name, target in COMMAND_GROUPS.items()}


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
        with vendor_output_to_stderr():
            return probe_fn()
    except Exception as exc:  # noqa: BLE001
        return ProbeResult(False, f"probe failed: {type(exc).__name__}: {exc}")


__all__ = ["BACKENDS", "Backend", "Kind", "ProbeResult", "backend_options", "backends", "build_rig",
           "command_groups", "create", "find_backend", "load_class", "options_model", "probe"]
