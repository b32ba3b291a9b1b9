"""Shared state of the MCAP replay twins: one opened recording per file per device context.

The replay arm and camera of one run share a :class:`ReplaySession` through the registry's
``context`` dict (key ``"mcap_replay"``). When the arm moves to a recorded pose it sets
``posed_t_ns`` (the recorded log time of that arm state); the camera then serves the colour
frame recorded nearest in time to it.
"""

from __future__ import annotations

import bisect
import threading
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator

from nbs_edge.config import Section, validate_options
from nbs_edge.recording import SessionReader

CONTEXT_KEY = "mcap_replay"


class ReplayOptions(Section):
    """Pacing and fault injection of a replay twin (``<section>.options`` of an ``mcap_replay`` backend)."""

    speed: float = Field(1.0, gt=0, le=1000, description="recorded time runs this many times faster than the clock")
    as_fast_as_possible: bool = Field(False, description="no pacing; every read delivers the next reading (tests)")
    loop: bool = Field(True, description="start over at the end of the recording (else reads time out there)")
    drop_every_n: int = Field(0, ge=0, description="drop recorded readings n, 2n, 3n, ... (0: none; 1 is refused)")
    latency_s: float = Field(0.0, ge=0, le=60, description="each reading arrives this much later than scheduled")
    disconnect_after_s: float | None = Field(None, gt=0, description="after this long connected, reads fail")
    freeze_feedback_after_s: float | None = Field(
        None, ge=0, description="arm only: feedback stops updating after this long (0: from the start)")
    joint_tolerance_rad: float = Field(0.05, gt=0, description="arm only: max per-joint distance of move_joints "
                                       "to a recorded configuration")
    move_speed_m_s: float | None = Field(None, gt=0, description="arm only: paced moves take distance / speed "
                                         "(None: arm.max_cartesian_speed_m_s)")
    source_id: str | None = Field(None, description="the recorded device id to replay (None: the configured id)")

    @field_validator("drop_every_n")
    @classmethod
    def _not_one(cls, v: int) -> int:
        if v == 1:
            raise ValueError("must be 0 (off) or >= 2 (1 would drop every reading)")
        return v

    @classmethod
    def from_options(cls, options: dict[str, Any], where: str) -> ReplayOptions:
        return validate_options(cls, options, where, "replay options")

    def dropped(self, index: int) -> bool:
        """Whether recorded reading ``index`` (0-based, counting every reading delivered) is dropped."""
        return self.drop_every_n > 0 and (index + 1) % self.drop_every_n == 0


class ReplaySession:
    """An opened recording plus the pose the replay arm holds (thread-safe reader access)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._reader: SessionReader | None = SessionReader(self.path)  # opening validates the file now
        self._users = 0
        self.lock = threading.Lock()
        self.posed_t_ns: int | None = None  # recorded log time of the arm state the replay arm holds
        self._frame_times: dict[tuple[str, str], list[int]] = {}

    @classmethod
    def shared(cls, context: dict[str, Any], path: str | Path) -> ReplaySession:
        """The session of ``path`` in this device context, opened on first use."""
        sessions: dict[str, ReplaySession] = context.setdefault(CONTEXT_KEY, {})
        key = str(Path(path).resolve())
        if key not in sessions:
            sessions[key] = cls(path)
        return sessions[key]

    def frame_times(self, camera_id: str, prefix: str = "") -> list[int]:
        key = (camera_id, prefix)
        if key not in self._frame_times:
            with self.lock:
                self._frame_times[key] = self.reader.frame_times(camera_id, prefix)
        return self._frame_times[key]

    def nearest_frame_time(self, camera_id: str, t_ns: int) -> int:
        times = self.frame_times(camera_id)
        i = bisect.bisect_left(times, t_ns)
        candidates = [times[j] for j in (i - 1, i) if 0 <= j < len(times)]
        return min(candidates, key=lambda t: abs(t - t_ns))

    @property
    def reader(self) -> SessionReader:
        if self._reader is None:
            self._reader = SessionReader(self.path)
        return self._reader

    def acquire(self) -> None:
        """A device connected: keep the file open."""
        self._users += 1

    def release(self) -> None:
        """A device closed: close the file when no device uses it (reopened on the next connect)."""
        self._users = max(0, self._users - 1)
        if self._users == 0 and self._reader is not None:
            with self.lock:
                self._reader.close()
                self._reader = None
