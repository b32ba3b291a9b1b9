"""Reading a device's calibration JSON file with typed errors that name the file; the nbs-edge camera
intrinsics file (``nbs-edge calibrate intrinsics``) for the camera drivers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera


def read_calibration_json(path: str | Path, device: str) -> tuple[Path, Any]:
    """(the path, the parsed JSON) of ``device``'s calibration file; DataError when missing or not JSON."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: {device} calibration file not found")
    try:
        return p, json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: not valid JSON: {exc}") from None


def camera_intrinsics_file(path: str | Path, serial: str | None, width: int, height: int,
                           device: str) -> PinholeCamera:
    """The intrinsics of an nbs-edge intrinsics file for camera ``serial`` at width x height (preferred over the
    factory calibration); DataError naming both serials when it was written for another camera."""
    from nbs_edge.calibration.files import intrinsics_for_camera

    return intrinsics_for_camera(path, serial, width, height, device)


def check_intrinsics_serial(path: str | Path, serial: str | None, device: str) -> None:
    """Refuse early (before opening the device) a file of another serial when the config names the serial."""
    from nbs_edge.calibration.files import load_intrinsics

    cal = load_intrinsics(path)
    if serial is not None and cal.serial != serial:
        raise DataError(f"{cal.path}: calibration is for camera serial '{cal.serial}', but {device} is configured "
                        f"as serial '{serial}'; recalibrate this camera (nbs-edge calibrate intrinsics)")
