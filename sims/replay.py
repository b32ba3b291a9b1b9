"""MCAP replay twins: a recorded session acting as camera, tactile sensor and arm.

* Streaming: readings are delivered at their recorded log times on the monotonic clock, divided
  by ``speed``; with ``as_fast_as_possible`` each ``read`` delivers the next recorded reading.
  Replayed readings get fresh provenance: this device's id, its own ``seq``, ``t_host_ns`` = now,
  ``t_device_ns`` = the recorded log time (the recording is the "device clock").
* Posed views (offline next-best-view): :meth:`McapReplayArm.move_to_pose` goes to the recorded
  arm state whose TCP pose (``/tf`` base -> ``<arm>/tcp``) is nearest the target, within
  ``arm.replay_pose_tolerance_m``; from then on the camera serves the colour frame recorded
  nearest in time to that arm state (a capture records, at each view, the arm state and the
  frame). Before the first move, camera and arm follow the recording.
* Faults (``<section>.options``, see :class:`ReplayOptions`): drop every n-th reading, add
  latency, disconnect after t seconds, freeze arm feedback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.hal.readings import RgbdFrame, TactileFrame
from nbs_edge.recording import topics
from nbs_edge.sims.replay_arm import McapReplayArm
from nbs_edge.sims.replay_base import StreamReplay, replay_path
from nbs_edge.sims.replay_session import ReplayOptions, ReplaySession

__all__ = ["McapReplayArm", "McapReplayCamera", "McapReplayTactile", "ReplayOptions", "ReplaySession"]


class McapReplayCamera(StreamReplay[RgbdFrame]):
    """RgbdCamera replaying ``/camera/<id>/...`` of a recording (see module docstring)."""

    kind = "camera"

    def __init__(self, session: ReplaySession, device_id: str = "camera0", options: ReplayOptions | None = None,
                 fps: float = 30.0) -> None:
        super().__init__(session, device_id, options or ReplayOptions())
        self.source_id = self._opts.source_id or device_id
        reader = session.reader
        reader.require_topics([topics.camera_color(self.source_id), topics.camera_depth(self.source_id),
                               topics.camera_calibration(self.source_id)])
        self._times = session.frame_times(self.source_id)
        with session.lock:
            self._intrinsics = next(reader.rgbd_frames(self.source_id, end_ns=self._times[0] + 1)).intrinsics
        self._fps = fps

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> McapReplayCamera:
        session = ReplaySession.shared(context, replay_path(cfg.camera, "camera"))
        opts = ReplayOptions.from_options(cfg.camera.options, "camera.options")
        return cls(session, cfg.camera.id, opts, cfg.camera.fps)

    @classmethod
    def open(cls, path: str | Path, device_id: str = "camera0", context: dict[str, Any] | None = None,
             **options: Any) -> McapReplayCamera:
        """Convenience: replay ``path`` with keyword replay options."""
        return cls(ReplaySession.shared(context if context is not None else {}, path), device_id,
                   ReplayOptions(**options))

    @property
    def intrinsics(self):  # noqa: ANN201 - PinholeCamera
        return self._intrinsics

    def _read_recorded(self, t_ns: int) -> RgbdFrame:
        return self._session.reader.rgbd_frame_at(self.source_id, t_ns)

    def _posed_time(self) -> int | None:
        posed = self._session.posed_t_ns
        return None if posed is None else self._session.nearest_frame_time(self.source_id, posed)

    def _posed_period_s(self) -> float:
        return 1.0 / self._fps


class McapReplayTactile(StreamReplay[TactileFrame]):
    """TactileSensor replaying ``/tactile/<id>/image`` (+ meta, pose) of a recording."""

    kind = "tactile"

    def __init__(self, session: ReplaySession, device_id: str = "tactile0",
                 options: ReplayOptions | None = None) -> None:
        super().__init__(session, device_id, options or ReplayOptions())
        self.source_id = self._opts.source_id or device_id
        image_topic = topics.tactile_image(self.source_id)
        session.reader.require_topics([image_topic])
        with session.lock:
            self._times = [m.log_time_ns for m in session.reader.messages([image_topic])]

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> McapReplayTactile:
        session = ReplaySession.shared(context, replay_path(cfg.tactile, "tactile"))
        return cls(session, cfg.tactile.id, ReplayOptions.from_options(cfg.tactile.options, "tactile.options"))

    @classmethod
    def open(cls, path: str | Path, device_id: str = "tactile0", context: dict[str, Any] | None = None,
             **options: Any) -> McapReplayTactile:
        return cls(ReplaySession.shared(context if context is not None else {}, path), device_id,
                   ReplayOptions(**options))

    def _read_recorded(self, t_ns: int) -> TactileFrame:
        for frame in self._session.reader.tactile_frames(self.source_id, start_ns=t_ns, end_ns=t_ns + 1):
            return frame
        raise DataError(f"{self._session.path}: no tactile frame of {self.source_id} at {t_ns}")


