"""OAK-D calibration: depthai ``CalibrationHandler`` from a device or a JSON file, to our camera models.

depthai stores extrinsic translations in centimetres; everything returned here is in metres.
Intrinsics for an output size follow the Camera node's default CROP resize: scale the calibrated
image to cover the output, then crop the centre.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.drivers.calibration_file import read_calibration_json
from nbs_edge.errors import DataError, MissingExtraError
from nbs_edge.geometry import PinholeCamera

CM_TO_M = 0.01


def require_depthai() -> Any:
    """The depthai module, or MissingExtraError naming the [oakd] extra."""
    try:
        import depthai
    except ModuleNotFoundError as exc:
        raise MissingExtraError("OAK-D camera", "depthai", "oakd") from exc
    return depthai


def socket_by_name(name: str) -> Any:
    dai = require_depthai()
    try:
        return getattr(dai.CameraBoardSocket, name)
    except AttributeError:
        known = ", ".join(k for k in dai.CameraBoardSocket.__members__ if k.startswith("CAM_"))
        raise DataError(f"unknown OAK-D camera socket '{name}'; known: {known}") from None


def load_calibration(path: str | Path) -> Any:
    """A ``dai.CalibrationHandler`` from an eeprom JSON file (as ``eepromToJsonFile`` writes)."""
    dai = require_depthai()
    p, data = read_calibration_json(path, "OAK-D")
    if not isinstance(data, dict) or not isinstance(data.get("cameraData"), list) or not data["cameraData"]:
        raise DataError(f"{p}: field 'cameraData' missing or empty (not a depthai eeprom JSON)")
    try:
        return dai.CalibrationHandler.fromJson(data)
    except Exception as exc:  # noqa: BLE001 - depthai raises RuntimeError/TypeError on a bad schema
        raise DataError(f"{p}: depthai rejected the calibration: {exc}") from None


def _calibrated_sockets(calib: Any) -> set[str]:
    data = calib.eepromToJson()
    dai = require_depthai()
    names = {int(v): k for k, v in dai.CameraBoardSocket.__members__.items() if k.startswith("CAM_")}
    return {names.get(int(entry[0]), str(entry[0])) for entry in data.get("cameraData", [])}


def color_intrinsics(calib: Any, socket_name: str, width: int, height: int, source: str = "calibration",
                     with_distortion: bool = True) -> PinholeCamera:
    """Pinhole model of ``socket_name`` resized (scale to cover, centre crop) to width x height."""
    socket = socket_by_name(socket_name)
    if socket_name not in _calibrated_sockets(calib):
        raise DataError(f"{source}: no intrinsics for camera socket {socket_name}")
    K, W, H = calib.getDefaultIntrinsics(socket)
    K = np.asarray(K, dtype=np.float64)
    if W <= 0 or H <= 0 or K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise DataError(f"{source}: invalid intrinsics for {socket_name}: {W}x{H}, K={K.tolist()}")
    s = max(width / W, height / H)
    fx, fy = K[0, 0] * s, K[1, 1] * s
    cx = K[0, 2] * s - (W * s - width) / 2.0
    cy = K[1, 2] * s - (H * s - height) / 2.0
    dist: tuple[float, ...] = ()
    if with_distortion:
        coeffs = [float(c) for c in calib.getDistortionCoefficients(socket)]
        if any(coeffs):
            dist = tuple((coeffs + [0.0] * 8)[:8])  # k1 k2 p1 p2 k3 k4 k5 k6 (thin-prism/tilt terms dropped)
    return PinholeCamera(width, height, fx, fy, cx, cy, dist)


def extrinsics_m(calib: Any, src_socket: str, dst_socket: str) -> np.ndarray:
    """T (4, 4) float64 mapping points of ``src_socket`` into ``dst_socket``, translation in metres."""
    try:
        T = np.asarray(calib.getCameraExtrinsics(socket_by_name(src_socket), socket_by_name(dst_socket)),
                       dtype=np.float64)
    except RuntimeError as exc:
        raise DataError(f"calibration: no extrinsics between {src_socket} and {dst_socket}: {exc}") from None
    T[:3, 3] *= CM_TO_M
    return T


def intrinsics_from_frame(frame: Any, width: int, height: int) -> PinholeCamera | None:
    """The device's own intrinsics of an ImgFrame (its ImgTransformation), None when it carries none."""
    try:
        t = frame.getTransformation()
        if not t.isValid() or tuple(t.getSize()) != (width, height):
            return None
        K = np.asarray(t.getIntrinsicMatrix(), dtype=np.float64)
        coeffs = [float(c) for c in t.getDistortionCoefficients()]
    except Exception:  # noqa: BLE001 - older firmware or synthetic frames: fall back to calibration
        return None
    if not (K[0, 0] > 0 and K[1, 1] > 0) or np.allclose(K, np.eye(3)):
        return None
    dist = tuple((coeffs + [0.0] * 8)[:8]) if any(coeffs) else ()
    return PinholeCamera(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist)


__all__ = ["CM_TO_M", "color_intrinsics", "extrinsics_m", "intrinsics_from_frame", "load_calibration",
           "require_depthai", "socket_by_name"]
