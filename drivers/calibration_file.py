"""Reading a device's calibration JSON file with typed errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from nbs_edge.errors import DataError


def read_calibration_json(path: str | Path, device: str) -> tuple[Path, Any]:
    """(the path, the parsed JSON) of ``device``'s calibration file; DataError when missing or not JSON."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: {device} calibration file not found")
    try:
        return p, json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: not valid JSON: {exc}") from None
