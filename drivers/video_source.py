"""Blocking frame source over OpenCV ``VideoCapture``: a V4L2 device by stable path, or a file.

The same class serves a real USB camera (``/dev/v4l/by-id/...``, V4L2 backend, MJPG, manual
exposure) and a synthetic stand-in (a video file or an image sequence such as ``frames/%04d.png``,
paced at the configured fps on the monotonic clock and looped). Every call blocks: run it in a
worker thread. Failures are typed errors that name the path.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nbs_edge.errors import (
    ConfigError,
    DataError,
    DeviceInitError,
    DeviceOperationError,
    DeviceUnavailableError,
)

STABLE_V4L2_PREFIXES = ("/dev/v4l/by-id/", "/dev/v4l/by-path/")
_INDEX_PATH_RE = re.compile(r"/dev/video[0-9]+")


@dataclass(frozen=True)
class CaptureSettings:
    """What to ask the camera for; files are checked against width/height."""

    width: int
    height: int
    fps: float
    fourcc: str = "MJPG"
    exposure: float | None = None  # V4L2 exposure_time_absolute (100 us units); None = leave auto


def classify_path(path: str, allow_index_path: bool = False, field: str = "device_path") -> str:
    """'v4l2' or 'file'; ConfigError for unstable ``/dev/videoN`` paths (unless allowed)."""
    if _INDEX_PATH_RE.fullmatch(path):
        if not allow_index_path:
            raise ConfigError(f"{field}: '{path}' is an enumeration-index path that can change between boots; "
                              f"use /dev/v4l/by-id/... (or set allow_index_path = true)")
        return "v4l2"
    if path.startswith("/dev/"):
        if not path.startswith(STABLE_V4L2_PREFIXES):
            raise ConfigError(f"{field}: '{path}' is not a V4L2 path; expected /dev/v4l/by-id/...")
        return "v4l2"
    return "file"


def _check_exists(path: str, kind: str) -> None:
    if kind == "v4l2" or "%" not in path:
        if not os.path.exists(path):
            raise DeviceUnavailableError(f"video source '{path}' does not exist")
        return
    first = next((path % i for i in range(0, 2) if os.path.exists(path % i)), None)
    if first is None:
        raise DeviceUnavailableError(f"image sequence '{path}': no frame {path % 0} or {path % 1}")


class OpenCvFrameSource:
    """``open()`` / ``read()`` / ``close()`` over cv2.VideoCapture; BGR uint8 (H, W, 3) frames."""

    def __init__(self, path: str, settings: CaptureSettings, allow_index_path: bool = False,
                 loop_file: bool = True, field: str = "device_path") -> None:
        self.path = path
        self.settings = settings
        self.kind = classify_path(path, allow_index_path, field)
        self.loop_file = loop_file
        self._cap: cv2.VideoCapture | None = None
        self._next_t = 0.0
        self.frames_read = 0

    def open(self) -> None:
        _check_exists(self.path, self.kind)
        s = self.settings
        if self.kind == "v4l2":
            cap = cv2.VideoCapture(self.path, cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            cap.release()
            raise DeviceUnavailableError(f"video source '{self.path}': OpenCV could not open it ({self.kind})")
        if self.kind == "v4l2":
            self._configure_v4l2(cap, s)
        self._cap = cap
        self._next_t = time.monotonic()

    def _configure_v4l2(self, cap: cv2.VideoCapture, s: CaptureSettings) -> None:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        cap.set(cv2.CAP_PROP_FPS, s.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if s.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 backend: 1 = manual, 3 = aperture priority
            if not cap.set(cv2.CAP_PROP_EXPOSURE, float(s.exposure)):
                cap.release()
                raise DeviceInitError(f"video source '{self.path}': camera refused exposure {s.exposure}")
        got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("ascii", "replace")
        if got != (s.width, s.height) or fourcc != s.fourcc:
            cap.release()
            raise DeviceInitError(f"video source '{self.path}': asked for {s.fourcc} {s.width}x{s.height}, "
                                  f"camera gives {fourcc} {got[0]}x{got[1]}")

    def read(self) -> tuple[np.ndarray, int | None]:
        """The next frame (BGR uint8 (H, W, 3)) and its device time in ns (None for files)."""
        if self._cap is None:
            raise DeviceOperationError(f"video source '{self.path}' is not open")
        if self.kind == "file":
            self._pace()
        ok, frame = self._cap.read()
        if not ok and self.kind == "file" and self.loop_file and self.frames_read > 0:
            self._cap.release()
            self._cap = cv2.VideoCapture(self.path)
            ok, frame = self._cap.read()
        if not ok or frame is None:
            raise DeviceOperationError(f"video source '{self.path}': no frame (unplugged or end of file)")
        self._check_frame(frame)
        self.frames_read += 1
        t_device_ns = None
        if self.kind == "v4l2":
            msec = self._cap.get(cv2.CAP_PROP_POS_MSEC)  # V4L2 buffer timestamp
            t_device_ns = int(msec * 1e6) if msec > 0 else None
        return frame, t_device_ns

    def _pace(self) -> None:
        """Release file frames at the configured rate, like a camera would."""
        now = time.monotonic()
        if self._next_t > now:
            time.sleep(self._next_t - now)
        self._next_t = max(self._next_t, now - 1.0 / self.settings.fps) + 1.0 / self.settings.fps

    def _check_frame(self, frame: np.ndarray) -> None:
        s = self.settings
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise DataError(f"video source '{self.path}': expected 8-bit BGR frames, got {frame.dtype} "
                            f"{frame.shape}")
        if frame.shape[:2] != (s.height, s.width):
            raise DataError(f"video source '{self.path}': frame is {frame.shape[1]}x{frame.shape[0]}, "
                            f"expected {s.width}x{s.height}")

    def close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()


def list_v4l2_by_id() -> list[str]:
    """Stable V4L2 device paths present on this machine."""
    root = Path("/dev/v4l/by-id")
    return sorted(str(p) for p in root.iterdir()) if root.is_dir() else []


__all__ = ["STABLE_V4L2_PREFIXES", "CaptureSettings", "OpenCvFrameSource", "classify_path", "list_v4l2_by_id"]
