"""The checks of ``nbs-edge doctor``: is this host ready for the configured cell, and what to fix if not.

Each check looks, never changes anything. The network check is one TCP connect to the configured arm
address and port with a timeout: no scan, no other address.
"""

from __future__ import annotations

import importlib.util
import os
import socket
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from nbs_edge import registry
from nbs_edge.config import NbsConfig
from nbs_edge.errors import NbsEdgeError
from nbs_edge.storage import estimate_session_bytes, free_bytes

Status = Literal["ok", "warn", "fail", "skip"]
UDEV_DIRS = (Path("/etc/udev/rules.d"), Path("/lib/udev/rules.d"), Path("/usr/lib/udev/rules.d"))
OAKD_VENDOR = "03e7"
# extra -> the modules it installs (what `pip install 'nbs-edge[extra]'` brings)
EXTRAS = {"live": ("foxglove", "viser"), "sims": ("trimesh",), "onnx": ("onnxruntime",), "masks": ("skimage",),
          "oakd": ("depthai",), "realsense": ("pyrealsense2",), "gpu": ("gsplat",), "sweep": ("ray",)}


@dataclass(frozen=True)
class Check:
    name: str
    status: Status
    detail: str
    fix: str = ""

    def as_dict(self) -> dict[str, str]:
        return asdict(self)


def _real(cfg: NbsConfig, kind: str) -> registry.Backend | None:
    section = getattr(cfg, kind)
    if section.type == "none":
        return None
    backend = registry.find_backend(kind, section.type)  # type: ignore[arg-type]
    return backend if backend.real else None


def check_udev(cfg: NbsConfig, dirs: tuple[Path, ...] = UDEV_DIRS) -> Check:
    """A udev rule giving the service user the OAK-D (USB vendor 03e7), when the camera is an OAK-D."""
    if cfg.camera.type != "oakd":
        return Check("udev rules", "skip", f"camera.type = '{cfg.camera.type}' needs no udev rule")
    for d in dirs:
        for rule in sorted(d.glob("*.rules")) if d.is_dir() else []:
            try:
                if OAKD_VENDOR in rule.read_text(errors="replace"):
                    return Check("udev rules", "ok", f"{rule} matches USB vendor {OAKD_VENDOR} (OAK-D)")
            except OSError:
                continue
    return Check("udev rules", "fail", f"no udev rule for USB vendor {OAKD_VENDOR} (OAK-D) in "
                 + ", ".join(str(d) for d in dirs),
                 "nbs-edge examples ~/nbs-edge && sudo cp ~/nbs-edge/systemd/udev/80-nbs-edge-oakd.rules "
                 "/etc/udev/rules.d/ && sudo udevadm control --reload-rules && sudo udevadm trigger; replug the camera")


def check_devices(cfg: NbsConfig) -> list[Check]:
    """Each configured real device: its SDK loads and the device is visible (the configured serial / path)."""
    out = []
    for kind in ("camera", "tactile", "safety"):
        backend = _real(cfg, kind)
        if backend is None:
            out.append(Check(f"{kind} device", "skip", f"{kind}.type = '{getattr(cfg, kind).type}' (no device)"))
            continue
        section = getattr(cfg, kind)
        path = getattr(section, "device_path", None) or getattr(section, "port", None)
        if path and str(path).startswith("/dev/"):
            if not Path(path).exists():
                out.append(Check(f"{kind} device", "fail", f"{path} does not exist",
                                 f"plug the {kind} in; list stable names with: ls -l /dev/v4l/by-id /dev/serial/by-id"))
                continue
            if "/by-id/" not in str(path) and "/by-path/" not in str(path):
                out.append(Check(f"{kind} device", "warn", f"{path} exists but is not a stable by-id path",
                                 "use the /dev/v4l/by-id/... or /dev/serial/by-id/... name (docs/hardware.md)"))
                continue
        res = registry.probe(backend)
        serial = getattr(section, "serial", None)
        if not res.usable:
            extra = f"pip install 'nbs-edge[{backend.extra}]'" if backend.extra else "see docs/hardware.md"
            out.append(Check(f"{kind} device", "fail", f"{backend.type}: {res.reason}", extra))
        elif serial and not any(serial in d for d in res.devices):
            out.append(Check(f"{kind} device", "fail", f"{backend.type}: serial {serial} not among the devices seen "
                             f"({', '.join(res.devices) or 'none'})", "check the cable and the udev rule; "
                             "`nbs-edge devices` lists what is visible"))
        elif backend.type in ("oakd", "realsense") and not res.devices:
            out.append(Check(f"{kind} device", "fail", f"{backend.type}: no device visible",
                             "check the USB cable (USB 3) and the udev rule"))
        else:
            out.append(Check(f"{kind} device", "ok", f"{backend.type}: {', '.join(res.devices) or res.reason or 'ok'}"))
    return out


def tcp_reachable(host: str, port: int, timeout_s: float) -> str | None:
    """One TCP connect to host:port; None when it succeeds, else the reason."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except TimeoutError:
        return f"no answer within {timeout_s:g} s"
    except OSError as exc:
        return exc.strerror or str(exc)


def check_arm_network(cfg: NbsConfig, timeout_s: float = 2.0) -> Check:
    """The configured Kortex address answers on its TCP port (one connect, nothing else is tried)."""
    if cfg.arm.type != "kortex":
        return Check("arm network", "skip", f"arm.type = '{cfg.arm.type}' is not a networked arm")
    where = f"{cfg.arm.host}:{cfg.arm.port}"
    reason = tcp_reachable(cfg.arm.host, cfg.arm.port, timeout_s)
    if reason is None:
        return Check("arm network", "ok", f"Kortex at {where} accepts TCP connections")
    return Check("arm network", "fail", f"Kortex at {where}: {reason}",
                 "check the Ethernet cable, the arm is powered, and this host has an address on the arm's subnet "
                 "(Gen3 default 192.168.1.10/24: give the host e.g. 192.168.1.11/24; docs/hardware.md)")


def check_disk(cfg: NbsConfig, runs_dir: Path | None = None) -> Check:
    """Free space where sessions are written: the session estimate plus the configured margin."""
    folder = Path(runs_dir or cfg.supervisor.out_dir)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    need = estimate_session_bytes(cfg).total_bytes + int(cfg.recording.free_space_margin_mb * (1 << 20))
    free = free_bytes(probe)
    detail = f"{folder}: {free / 2**30:.1f} GiB free, a session needs about {need / 2**30:.2f} GiB (with margin)"
    if free >= need:
        return Check("disk space", "ok", detail)
    return Check("disk space", "fail", detail, f"free space on {probe} or set supervisor.out_dir / --runs-dir elsewhere")


def check_cpu(cfg: NbsConfig) -> Check:
    """The splat kernel's SIMD level and the thread settings."""
    from nbs_edge.splat import kernel

    cores = os.cpu_count() or 1
    omp = os.environ.get("OMP_NUM_THREADS")
    threads = (f"splat.torch_threads = {cfg.splat.torch_threads}, splat.raster_threads = "
               f"{cfg.splat.raster_threads}, OMP_NUM_THREADS = {omp or 'unset'}, "
               f"OMP_WAIT_POLICY = {os.environ.get('OMP_WAIT_POLICY', 'unset')}, {cores} CPUs")
    if not kernel.available():
        return Check("CPU kernel", "fail", f"compiled splat kernel not loaded ({kernel.load_error()}); {threads}",
                     "reinstall nbs-edge so the C kernel builds (a C compiler is needed: apt install build-essential)")
    level = kernel.SIMD_LEVELS[kernel.simd_level()]
    if kernel.simd_level() == 0:
        return Check("CPU kernel", "warn", f"kernel loaded, portable loops only (no AVX2); {threads}",
                     "expected on CPUs without AVX2: training is slower, results are the same")
    return Check("CPU kernel", "ok", f"kernel loaded, {level} inner loops; {threads}")


def needed_extras(cfg: NbsConfig) -> set[str]:
    """Extras the configured run needs."""
    need = set()
    for kind in ("camera", "tactile", "arm", "safety"):
        section = getattr(cfg, kind)
        if section.type != "none":
            extra = registry.find_backend(kind, section.type).extra  # type: ignore[arg-type]
            if extra:
                need.add(extra)
    if cfg.live.enabled:
        need.add("live")
    if cfg.priors.mono_depth.type == "onnx" or cfg.priors.masks.type == "sam2":
        need.add("onnx")
    if cfg.priors.masks.type in ("fallback", "auto"):
        need.add("masks")
    return need


def check_extras(cfg: NbsConfig, find: Callable[[str], object] = importlib.util.find_spec) -> list[Check]:
    """Which optional extras are installed; a missing one the config needs fails."""
    need = needed_extras(cfg)
    out = []
    for extra, modules in EXTRAS.items():
        missing = [m for m in modules if find(m) is None]
        fix = f"pip install 'nbs-edge[{extra}]'"
        if not missing:
            out.append(Check(f"extra [{extra}]", "ok", "installed" + (" (this config uses it)" if extra in need else "")))
        elif extra in need:
            out.append(Check(f"extra [{extra}]", "fail", f"needed by this config; missing {', '.join(missing)}", fix))
        else:
            out.append(Check(f"extra [{extra}]", "skip", f"not installed ({', '.join(missing)}); this config does not "
                             "need it", fix))
    return out


def check_calibration(cfg: NbsConfig) -> list[Check]:
    """Calibration files named by the config exist, parse, and belong to the configured devices."""
    from nbs_edge.calibration.files import load_intrinsics

    out = []
    if cfg.camera.intrinsics_file:
        path = Path(cfg.camera.intrinsics_file)
        try:
            cal = load_intrinsics(path)
        except NbsEdgeError as exc:
            out.append(Check("camera intrinsics", "fail", str(exc), "nbs-edge calibrate intrinsics (docs/hardware.md)"))
        else:
            if cfg.camera.serial and cal.serial != cfg.camera.serial:
                out.append(Check("camera intrinsics", "fail", f"{path} is for camera serial {cal.serial}, the config's "
                                 f"camera is {cfg.camera.serial}", "recalibrate this camera: nbs-edge calibrate "
                                 "intrinsics"))
            else:
                out.append(Check("camera intrinsics", "ok", f"{path}: serial {cal.serial}, rms {cal.rms_px:.2f} px"))
    elif _real(cfg, "camera") is not None:
        out.append(Check("camera intrinsics", "warn", "no camera.intrinsics_file: the factory calibration is used",
                         "nbs-edge calibrate intrinsics, then set camera.intrinsics_file"))
    he = cfg.hand_eye.calibration_file
    if he:
        ok = Path(he).is_file()  # it parsed when the config loaded; a file removed since fails here
        out.append(Check("hand-eye", "ok" if ok else "fail", f"{he}" + ("" if ok else " not found"),
                         "" if ok else "nbs-edge calibrate hand-eye"))
    elif _real(cfg, "camera") is not None:
        out.append(Check("hand-eye", "warn", "hand_eye.T_tcp_camera is the default (the Gen3 vision module's "
                         "nominal mount)", "nbs-edge calibrate hand-eye, then set hand_eye.calibration_file"))
    if cfg.tactile.type == "densetact":
        path = cfg.tactile.calibration_file
        ok = bool(path) and Path(path).is_file()
        out.append(Check("tactile calibration", "ok" if ok else "fail", f"{path or 'tactile.calibration_file unset'}"
                         + ("" if ok else " (missing)"), "" if ok else "nbs-edge calibrate tactile"))
    return out or [Check("calibration", "skip", "no real devices configured")]


def run_checks(cfg: NbsConfig, runs_dir: Path | None = None, timeout_s: float = 2.0) -> list[Check]:
    """Every check, in the order a lab fixes things."""
    return [check_udev(cfg), *check_devices(cfg), check_arm_network(cfg, timeout_s), check_disk(cfg, runs_dir),
            check_cpu(cfg), *check_extras(cfg), *check_calibration(cfg)]
