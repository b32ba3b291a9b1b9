"""The calibration files: camera intrinsics (with the camera serial), hand-eye, DenseTact gel.

Every file is JSON, written atomically (a temporary file in the same folder, then renamed), and
carries ``created_utc``, ``nbs_edge_version`` and ``git_commit`` (None outside a checkout).

Intrinsics (``nbs-edge calibrate intrinsics``; the drivers read it through ``camera.intrinsics_file``)::

    {"format": "nbs-edge/camera-intrinsics", "version": 1, "serial": "18443010D1", "camera_id": "camera0",
     "model": "pinhole", "width": 640, "height": 480, "fx": .., "fy": .., "cx": .., "cy": ..,
     "dist": [k1, k2, p1, p2(, k3(, k4, k5, k6))]          # model "fisheye": "k": [k1, k2, k3, k4]
     "rms_px": .., "views_used": .., "board": {...}}

Hand-eye (``nbs-edge calibrate hand-eye``; the config names it as ``hand_eye.calibration_file``)::

    {"format": "nbs-edge/hand-eye", "version": 1,
     "T_tcp_camera": [[4x4]], "camera": {"method": .., "consistency_mm": .., "consistency_deg": .., ...},
     "T_tcp_tactile": [[4x4]], "tactile": {"source": "cad", ...}}     # each tool optional, kept on rewrite

DenseTact (``nbs-edge calibrate tactile``): exactly the format ``drivers/densetact.py`` reads, plus
``reference_image`` (file name of the no-contact reference PNG beside it) and the provenance keys.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.about import VERSION as NBS_EDGE_VERSION
from nbs_edge.about import git_commit
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera

INTRINSICS_FORMAT = "nbs-edge/camera-intrinsics"
HAND_EYE_FORMAT = "nbs-edge/hand-eye"
VERSION = 1
HAND_EYE_TOOLS = ("camera", "tactile")


# --------------------------------------------------------------------------- writing


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder (no partial file on failure)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


def atomic_write_json(path: str | Path, obj: dict[str, Any]) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def provenance() -> dict[str, Any]:
    """created_utc, nbs_edge_version and git_commit for a results file."""
    return {"created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "nbs_edge_version": NBS_EDGE_VERSION,
            "git_commit": git_commit()}


# --------------------------------------------------------------------------- intrinsics


@dataclass(frozen=True)
class IntrinsicsFile:
    """A camera intrinsics calibration: which camera (serial), its model, and how good it was."""

    serial: str
    camera: PinholeCamera | FisheyeCamera
    rms_px: float
    views_used: int
    path: str = "<intrinsics>"

    @property
    def model(self) -> str:
        return "fisheye" if isinstance(self.camera, FisheyeCamera) else "pinhole"


def intrinsics_dict(serial: str, camera: PinholeCamera | FisheyeCamera, rms_px: float, views_used: int,
                    extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The intrinsics file's JSON object (see the module docstring)."""
    if not serial:
        raise DataError("intrinsics file: the camera serial is empty (set camera.serial)")
    d: dict[str, Any] = {"format": INTRINSICS_FORMAT, "version": VERSION, "serial": str(serial)}
    d.update(extra or {})
    d.update(model="fisheye" if isinstance(camera, FisheyeCamera) else "pinhole", width=camera.width,
             height=camera.height, fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy)
    if isinstance(camera, FisheyeCamera):
        d["k"] = [float(v) for v in camera.k]
    else:
        d["dist"] = [float(v) for v in camera.dist]
    d.update(rms_px=float(rms_px), views_used=int(views_used))
    d.update(provenance())
    return d


def _num(data: dict, key: str, src: str) -> float:
    v = data.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise DataError(f"{src}: field '{key}' missing or not a finite number (got {v!r})")
    return float(v)


def _nums(data: dict, key: str, src: str, lengths: tuple[int, ...]) -> tuple[float, ...]:
    v = data.get(key)
    if not isinstance(v, list) or len(v) not in lengths or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v):
        raise DataError(f"{src}: field '{key}' must be a list of {' or '.join(map(str, lengths))} finite numbers, "
                        f"got {v!r}")
    return tuple(float(x) for x in v)


def _read_json(path: str | Path, what: str) -> tuple[str, dict[str, Any]]:
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: {what} file not found")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise DataError(f"{p}: expected a JSON object, got {type(data).__name__}")
    return str(p), data


def parse_intrinsics(data: dict[str, Any], src: str = "<intrinsics>") -> IntrinsicsFile:
    if data.get("format") != INTRINSICS_FORMAT:
        raise DataError(f"{src}: not an nbs-edge intrinsics file (format {data.get('format')!r}, "
                        f"expected {INTRINSICS_FORMAT!r})")
    serial = data.get("serial")
    if not isinstance(serial, str) or not serial:
        raise DataError(f"{src}: field 'serial' missing or empty")
    w, h = data.get("width"), data.get("height")
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        raise DataError(f"{src}: fields 'width'/'height' must be positive integers, got {w!r}x{h!r}")
    f = [_num(data, k, src) for k in ("fx", "fy", "cx", "cy")]
    model = data.get("model")
    try:
        if model == "pinhole":
            cam: PinholeCamera | FisheyeCamera = PinholeCamera(w, h, *f, _nums(data, "dist", src, (0, 4, 5, 8)))
        elif model == "fisheye":
            cam = FisheyeCamera(w, h, *f, _nums(data, "k", src, (4,)))  # type: ignore[arg-type]
        else:
            raise DataError(f"{src}: field 'model' must be 'pinhole' or 'fisheye', got {model!r}")
    except DataError as exc:
        raise DataError(f"{src}: {exc}") from None
    return IntrinsicsFile(serial, cam, _num(data, "rms_px", src), int(_num(data, "views_used", src)), src)


def load_intrinsics(path: str | Path) -> IntrinsicsFile:
    """Read and validate an intrinsics file (DataError naming the file and field)."""
    src, data = _read_json(path, "camera intrinsics")
    return parse_intrinsics(data, src)


def intrinsics_for_camera(path: str | Path, serial: str | None, width: int, height: int,
                          device: str = "camera") -> PinholeCamera:
    """The pinhole intrinsics of ``path`` for the camera ``serial`` streaming ``width`` x ``height``.

    DataError when the file belongs to another serial (naming both), is a fisheye model, or was
    calibrated at another image size.
    """
    cal = load_intrinsics(path)
    if serial is None:
        raise DataError(f"{cal.path}: {device} has no serial to check against the file's serial '{cal.serial}'")
    if cal.serial != serial:
        raise DataError(f"{cal.path}: calibration is for camera serial '{cal.serial}', but {device} is serial "
                        f"'{serial}'; recalibrate this camera (nbs-edge calibrate intrinsics)")
    if not isinstance(cal.camera, PinholeCamera):
        raise DataError(f"{cal.path}: a fisheye calibration cannot serve the RGB-D {device} (pinhole model)")
    if cal.camera.size != (width, height):
        raise DataError(f"{cal.path}: calibrated at {cal.camera.width}x{cal.camera.height}, {device} streams "
                        f"{width}x{height}; calibrate at the configured size")
    return cal.camera


# --------------------------------------------------------------------------- hand-eye


def _pose(value: Any, src: str, key: str) -> np.ndarray:
    T = np.asarray(value, dtype=np.float64) if isinstance(value, list) else np.zeros(0)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DataError(f"{src}: field '{key}' must be a 4x4 matrix of finite numbers")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or \
            np.linalg.det(R) < 0:
        raise DataError(f"{src}: field '{key}' is not a rigid transform")
    return T


def read_hand_eye(path: str | Path) -> dict[str, np.ndarray]:
    """The transforms a hand-eye file holds: {"T_tcp_camera": [4, 4], "T_tcp_tactile": [4, 4]} (each optional)."""
    src, data = _read_json(path, "hand-eye calibration")
    if data.get("format") != HAND_EYE_FORMAT:
        raise DataError(f"{src}: not an nbs-edge hand-eye file (format {data.get('format')!r})")
    out = {f"T_tcp_{tool}": _pose(data[f"T_tcp_{tool}"], src, f"T_tcp_{tool}")
           for tool in HAND_EYE_TOOLS if f"T_tcp_{tool}" in data}
    if not out:
        raise DataError(f"{src}: holds neither T_tcp_camera nor T_tcp_tactile")
    return out


def hand_eye_dict(path: str | Path, tool: str, T_tcp_tool: np.ndarray, details: dict[str, Any]) -> dict[str, Any]:
    """The hand-eye file's new content: ``tool``'s transform and details replaced, the other tool's kept."""
    if tool not in HAND_EYE_TOOLS:
        raise DataError(f"hand-eye tool must be one of {', '.join(HAND_EYE_TOOLS)}, got {tool!r}")
    p = Path(path)
    data: dict[str, Any] = {"format": HAND_EYE_FORMAT, "version": VERSION}
    if p.exists():
        src, old = _read_json(p, "hand-eye calibration")
        if old.get("format") != HAND_EYE_FORMAT:
            raise DataError(f"{src}: exists and is not an nbs-edge hand-eye file; not overwriting it")
        data.update({k: v for k, v in old.items() if k not in ("format", "version")})
    data[f"T_tcp_{tool}"] = np.asarray(_pose(np.asarray(T_tcp_tool).tolist(), str(p), f"T_tcp_{tool}")).tolist()
    data[tool] = {**details, **provenance()}
    return data


# --------------------------------------------------------------------------- DenseTact


def densetact_dict(calibration_id: str, image_size: tuple[int, int], center: tuple[float, float], radius: float,
                   crop_size: int, exposure: float, fisheye: FisheyeCamera,
                   reference_image: str | None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The per-sensor DenseTact calibration object in the format ``drivers/densetact.py`` reads."""
    d: dict[str, Any] = {"calibration_id": calibration_id, "image_size": [int(image_size[0]), int(image_size[1])],
                         "center": [float(center[0]), float(center[1])], "radius": float(radius),
                         "crop_size": int(crop_size), "exposure": float(exposure),
                         "fisheye": {"fx": fisheye.fx, "fy": fisheye.fy, "cx": fisheye.cx, "cy": fisheye.cy,
                                     "k": [float(v) for v in fisheye.k]}}
    if reference_image is not None:
        d["reference_image"] = reference_image
    d.update(extra or {})
    d.update(provenance())
    return d


__all__ = ["HAND_EYE_FORMAT", "INTRINSICS_FORMAT", "IntrinsicsFile", "atomic_write_bytes", "atomic_write_json",
           "densetact_dict", "git_commit", "hand_eye_dict", "intrinsics_dict", "intrinsics_for_camera",
           "load_intrinsics", "parse_intrinsics", "provenance", "read_hand_eye"]
