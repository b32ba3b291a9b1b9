"""SessionWriter: one MCAP file per session, readable in Foxglove, crash-safe to the last chunk.

Every message written also goes to the optional live sink (:class:`~nbs_edge.recording.live.LiveSink`,
a Foxglove WebSocket server): one code path, the same topics, schemas and bytes.

Time: callers give host times on the monotonic clock (``t_host_ns``), as readings carry them. The
file's ``log_time`` is wall-clock UTC: the monotonic time plus ``clock_offset_ns`` (wall - monotonic,
taken once when the file is opened and stored in the ``clock`` metadata record), so Foxglove shows
real dates while the order and spacing of the monotonic clock are kept exactly. The messages' own
``timestamp`` fields keep the monotonic time; :class:`~nbs_edge.recording.reader.SessionReader` maps
``log_time`` back to it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from nbs_edge.config import RecordingConfig
from nbs_edge.errors import DataError
from nbs_edge.hal.readings import ArmState, Provenance, RgbdFrame, TactileFrame
from nbs_edge.recording import codec, topics
from nbs_edge.recording.schemas import json_schema_data, protobuf_schema_data
from nbs_edge.storage import as_storage_full

if TYPE_CHECKING:
    from nbs_edge.recording.live import LiveSink

PROFILE = "nbs-edge"
CLOCK_METADATA = "clock"  # metadata record: wall_minus_monotonic_ns (log_time = monotonic time + it)
_log = logging.getLogger(__name__)
_MSG_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel id, sequence, log time, publish time


def _jsonable(obj: Any) -> Any:
    """numpy scalars/arrays to Python; non-finite floats to the strings 'NaN', 'Infinity', '-Infinity'."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return "NaN" if math.isnan(obj) else ("Infinity" if obj > 0 else "-Infinity")
    if obj is None or isinstance(obj, str | int | float | bool):
        return obj
    raise DataError(f"value of type {type(obj).__name__} cannot be recorded as JSON")


# (parent, child, T_parent_child) edges of the TF tree that one arm state implies (the arm's links, the
# TCP, the camera and the tactile sensor on it); set by whoever knows the kinematics (the supervisor)
ArmTree = Callable[[ArmState], list[tuple[str, str, np.ndarray]]]


def _times(p: Provenance) -> tuple[int, int]:
    """(log_time, publish_time): host arrival time and device time (host time when no device clock)."""
    return int(p.t_host_ns), int(p.t_device_ns if p.t_device_ns is not None else p.t_host_ns)


class SessionWriter:
    """Writes a session MCAP (zstd chunks <= cfg.chunk_size_bytes, flushed + fsynced every flush_interval_s).

    Thread-safe. Topics and frame ids follow :mod:`nbs_edge.recording.topics`. A message larger than the
    chunk size goes alone into its own chunk. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | Path, cfg: RecordingConfig | None = None,
                 metadata: dict[str, str] | None = None, overwrite: bool = True,
                 live: LiveSink | None = None) -> None:
        """Create (or, with ``overwrite``, truncate) ``path``; ``metadata`` goes into a 'session' record;
        every message also goes to ``live`` when given."""
        self.path = Path(path)
        self.cfg = cfg or RecordingConfig()
        if not overwrite and self.path.exists() and self.path.stat().st_size > 0:
            raise DataError(f"{self.path}: a recording already exists there (overwrite=False)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - kept open for the session
        self._mcap = Writer(self._file, chunk_size=self.cfg.chunk_size_bytes, compression=CompressionType.ZSTD)
        self._mcap.start(profile=PROFILE, library="nbs-edge")
        self._lock = threading.RLock()
        self.live = live
        self.arm_tree: ArmTree | None = None
        self.clock_offset_ns = time.time_ns() - time.monotonic_ns()
        self._schemas: dict[tuple[str, str], int] = {}
        self._schema_data: dict[tuple[str, str], bytes] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._pending = 0  # bytes in the open chunk (our count of the records MCAP buffers)
        self._pending_msgs = 0
        self._last_flush = time.monotonic()
        self._closed = False
        self.messages_written = 0
        self.flushes = 0
        self.flush_error: OSError | None = None
        self.write_metadata(CLOCK_METADATA, {"wall_minus_monotonic_ns": self.clock_offset_ns,
                                             "log_time": "wall clock UTC ns = monotonic host time + "
                                                         "wall_minus_monotonic_ns"})
        if metadata:
            self.write_metadata("session", metadata)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"mcap-flush:{self.path.name}", daemon=True)
        self._flusher.start()

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Close the open chunk, write it and fsync: everything written so far survives a crash."""
        with self._lock:
            if self._closed:
                return
            self._flush_locked()

    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            try:
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as exc:
                self._raise_typed(exc, "finishing the session recording")
            finally:
                self._file.close()
        if self._flusher is not threading.current_thread():
            self._flusher.join(timeout=2.0)

    def _flush_locked(self) -> None:
        try:
            self._mcap.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._raise_typed(exc, "flushing the session recording")
        if self._pending_msgs:
            self.flushes += 1
            self._pending = self._pending_msgs = 0
        self._last_flush = time.monotonic()

    def _raise_typed(self, exc: OSError, what: str) -> None:
        """Re-raise ``exc``: as a StorageFullError naming this file when the disk is full."""
        full = as_storage_full(exc, self.path, self._pending, what)
        if full is None:
            raise exc
        raise full from exc

    def _flush_loop(self) -> None:
        period = self.cfg.flush_interval_s
        while not self._stop.wait(period / 4):
            with self._lock:
                if self._closed:
                    return
                if self._pending_msgs and time.monotonic() - self._last_flush >= period * 0.9:
                    try:
                        self._flush_locked()
                    except OSError as exc:  # disk full, unplugged: keep trying; writes raise it too
                        self.flush_error = exc
                        _log.error("%s: periodic flush failed: %s", self.path, exc)

    # ------------------------------------------------------------------ raw channel writing

    def _registration(self, topic: str, schema_name: str, encoding: str,
                      json_schema: dict[str, Any] | None) -> tuple[int, bytes | None]:
        """(bytes the schema + channel records add to the chunk, schema data if the schema is new)."""
        schema_encoding = "protobuf" if encoding == "protobuf" else "jsonschema"
        size = 1 + 8 + 2 + 2 + 4 + len(topic.encode()) + 4 + len(encoding) + 4
        if (schema_name, schema_encoding) in self._schemas:
            return size, None
        data = protobuf_schema_data(schema_name) if encoding == "protobuf" else json_schema_data(schema_name,
                                                                                                 json_schema)
        return size + 1 + 8 + 2 + 4 + len(schema_name) + 4 + len(schema_encoding) + 4 + len(data), data

    def _register(self, topic: str, schema_name: str, encoding: str, schema_data: bytes | None) -> int:
        schema_encoding = "protobuf" if encoding == "protobuf" else "jsonschema"
        key = (schema_name, schema_encoding)
        if schema_data is not None:
            self._schemas[key] = self._mcap.register_schema(schema_name, schema_encoding, schema_data)
            self._schema_data[key] = schema_data
        channel_id = self._mcap.register_channel(topic, encoding, self._schemas[key])
        self._channels[topic] = (channel_id, schema_name)
        if self.live is not None:
            self.live.advertise(topic, schema_name, schema_encoding, encoding, self._schema_data[key])
        return channel_id

    def file_time(self, t_ns: int) -> int:
        """The file's log_time (wall clock) of a monotonic host time."""
        return int(t_ns) + self.clock_offset_ns

    def _write(self, topic: str, schema_name: str, data: bytes, log_time: int, publish_time: int,
               seq: int = 0, encoding: str = "protobuf", json_schema: dict[str, Any] | None = None) -> None:
        if log_time < 0 or publish_time < 0:
            raise DataError(f"{self.path}: {topic}: negative timestamp ({log_time}, {publish_time})")
        with self._lock:
            if self._closed:
                raise DataError(f"{self.path}: writer is closed (topic {topic})")
            size = _MSG_OVERHEAD + len(data)
            known = self._channels.get(topic)
            if known is not None and known[1] != schema_name:
                raise DataError(f"{self.path}: topic {topic} already carries {known[1]}, not {schema_name}")
            reg_size, schema_data = (0, None) if known else self._registration(topic, schema_name, encoding,
                                                                                json_schema)
            if self._pending_msgs and self._pending + reg_size + size > self.cfg.chunk_size_bytes:
                self._flush_locked()  # keep every chunk within chunk_size_bytes
            channel_id = known[0] if known else self._register(topic, schema_name, encoding, schema_data)
            file_log = self.file_time(log_time)
            file_pub = file_log if publish_time == log_time else int(publish_time)  # a device clock: as it is
            self._mcap.add_message(channel_id, log_time=file_log, data=data, publish_time=file_pub,
                                   sequence=seq & 0xFFFFFFFF)
            if self.live is not None:
                self.live.publish(topic, data, file_log)
            self._pending += reg_size + size
            self._pending_msgs += 1
            self.messages_written += 1
            if self._pending > self.cfg.chunk_size_bytes or time.monotonic() - self._last_flush >= self.cfg.flush_interval_s:  # an oversize message: MCAP closed its chunk
                self._flush_locked()

    # ------------------------------------------------------------------ typed writers

    def write_pose(self, parent: str, child: str, T: np.ndarray, t_ns: int, prefix: str = "",
                   seq: int = 0, t_device_ns: int | None = None) -> None:
        """FrameTransform parent->child (T = T_parent_child) on ``<prefix>/tf``; frame ids used as given."""
        data = codec.encode_transform(parent, child, T, t_ns)
        self._write(topics.tf(prefix), "foxglove.FrameTransform", data, int(t_ns),
                    int(t_device_ns if t_device_ns is not None else t_ns), seq)

    def _write_group(self, items: list[tuple[str, str, bytes, str]], log: int, pub: int, seq: int) -> None:
        """Messages of one reading (topic, schema, data, encoding), encoded beforehand, written together."""
        with self._lock:
            for topic, schema_name, data, encoding in items:
                self._write(topic, schema_name, data, log, pub, seq, encoding)

    def write_rgbd(self, frame: RgbdFrame, camera_id: str | None = None, prefix: str = "") -> None:
        """Pose (``<prefix>/camera/<id>/pose`` when T_base_camera is set), calibration, depth and colour of one
        frame; a ground-truth frame (``prefix``) also puts its pose on ``<prefix>/tf`` (base -> ``gt/<id>``).

        All share log_time = t_host_ns and sequence = provenance.seq: that pairs them on reading. Everything
        is encoded before anything is written, so a bad frame leaves nothing behind.
        """
        cam = camera_id or frame.provenance.device_id
        fid = topics.frame_id(cam, prefix)
        log, pub = _times(frame.provenance)
        items = []
        if frame.T_base_camera is not None:
            items += self._pose_items(topics.camera_pose(cam, prefix), fid, frame.T_base_camera, log, prefix)
        items += [
            (topics.camera_calibration(cam, prefix), "foxglove.CameraCalibration",
             codec.encode_calibration(frame.intrinsics, fid, log), "protobuf"),
            (topics.camera_depth(cam, prefix), "foxglove.RawImage",
             codec.encode_depth(frame.depth, self.cfg.depth_encoding, fid, log), "protobuf"),
            (topics.camera_color(cam, prefix), "foxglove.CompressedImage",
             codec.encode_color(frame.color, self.cfg.color_format, self.cfg.jpeg_quality, fid, log), "protobuf"),
        ]
        self._write_group(items, log, pub, frame.provenance.seq)

    @staticmethod
    def _pose_items(topic: str, fid: str, T: np.ndarray, log: int, prefix: str) -> list[tuple[str, str, bytes, str]]:
        """The reading's pose as PoseInFrame; ground truth (a prefix) also as a TF edge from the base."""
        items = [(topic, "foxglove.PoseInFrame", codec.encode_pose(topics.BASE_FRAME, T, log), "protobuf")]
        if prefix:
            items.append((topics.tf(prefix), "foxglove.FrameTransform",
                          codec.encode_transform(topics.BASE_FRAME, fid, T, log), "protobuf"))
        return items

    def write_arm_state(self, state: ArmState, arm_id: str | None = None) -> None:
        """``/arm/<id>/tcp_pose`` (the measured TCP pose), ``/arm/<id>/status`` (mode, faults),
        ``/arm/<id>/joint_states``, and on ``/tf`` the tree edges :attr:`arm_tree` derives from the state
        (else base -> ``<arm>/tcp``)."""
        arm = arm_id or state.provenance.device_id
        log, pub = _times(state.provenance)
        status = {"mode": str(state.mode), "faults": list(state.faults), "device_id": state.provenance.device_id}
        edges = self.arm_tree(state) if self.arm_tree is not None else [
            (topics.BASE_FRAME, topics.tcp_frame(arm), state.T_base_tcp)]
        self._write_group([
            (topics.arm_tcp_pose(arm), "foxglove.PoseInFrame",
             codec.encode_pose(topics.BASE_FRAME, state.T_base_tcp, log), "protobuf"),
            (topics.arm_status(arm), "nbs.ArmStatus", _json_bytes(topics.arm_status(arm), status), "json"),
            (topics.arm_joint_states(arm), "foxglove.JointStates",
             codec.encode_joint_states(state.joint_positions, log), "protobuf"),
            *[(topics.TF, "foxglove.FrameTransform", codec.encode_transform(parent, child, T, log), "protobuf")
              for parent, child, T in edges],
        ], log, pub, state.provenance.seq)

    def write_tactile(self, frame: TactileFrame, sensor_id: str | None = None, prefix: str = "") -> None:
        """Optional pose (``/tactile/<id>/pose``), ``/tactile/<id>/meta`` (calibration id, fisheye model), PNG image."""
        sid = sensor_id or frame.provenance.device_id
        fid = topics.frame_id(sid, prefix)
        log, pub = _times(frame.provenance)
        items = []
        if frame.T_base_sensor is not None:
            items += self._pose_items(topics.tactile_pose(sid, prefix), fid, frame.T_base_sensor, log, prefix)
        meta = {"calibration_id": frame.calibration_id, "device_id": frame.provenance.device_id,
                "camera": None if frame.camera is None else _fisheye_dict(frame.camera)}
        items += [
            (topics.tactile_meta(sid, prefix), "nbs.TactileMeta", _json_bytes(topics.tactile_meta(sid, prefix), meta),
             "json"),
            (topics.tactile_image(sid, prefix), "foxglove.CompressedImage",
             codec.encode_color(frame.image, "png", 100, fid, log), "protobuf"),
        ]
        self._write_group(items, log, pub, frame.provenance.seq)

    def write_image(self, topic: str, array: np.ndarray, t_ns: int | None = None, frame_id: str = "",
                    seq: int = 0) -> None:
        """An extra image as RawImage: uint8 HxW mono8 (bool as 0/1), uint8 HxWx3 rgb8, uint16 mono16,
        float32 32FC1 (masks, instance ids, aligned depth...). t_ns defaults to now (monotonic)."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        self._write(topic, "foxglove.RawImage", codec.encode_raw(array, frame_id, t), t, t, seq)

    def write_point_cloud(self, topic: str, points: np.ndarray, t_ns: int | None = None,
                          frame_id: str = topics.BASE_FRAME, normals: np.ndarray | None = None, seq: int = 0) -> None:
        """A PointCloud (float32 x, y, z [N, 3], optional nx, ny, nz) in ``frame_id`` (default the base frame).
        t_ns defaults to now (monotonic)."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        self._write(topic, "foxglove.PointCloud", codec.encode_point_cloud(points, frame_id, t, normals), t, t, seq)

    def write_json(self, topic: str, obj: dict[str, Any], t_ns: int | None = None,
                   schema_name: str = "nbs.Event", schema: dict[str, Any] | None = None, seq: int = 0) -> None:
        """A JSON message (our events, selection scores, metrics...). t_ns defaults to now (monotonic)."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        self._write(topic, schema_name, _json_bytes(topic, obj), t, t, seq, "json", schema)

    def write_event(self, kind: str, message: str = "", level: str = "info", t_ns: int | None = None,
                    **data: Any) -> None:
        """Shorthand for an ``/events`` message (nbs.Event)."""
        self.write_json(topics.EVENTS, {"kind": kind, "message": message, "level": level, "data": data}, t_ns)

    def write_log(self, message: str, level: str = "info", name: str = "nbs-edge", t_ns: int | None = None) -> None:
        """A ``/log`` message (foxglove.Log: the Log panel); level debug/info/warning/error/fatal."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        self._write(topics.LOG, "foxglove.Log", codec.encode_log(message, level, name, t), t, t)

    def write_message(self, topic: str, schema_name: str, data: bytes, t_ns: int | None = None) -> None:
        """An already encoded Foxglove protobuf message (PointCloud, SceneUpdate, ... of :mod:`.scene`)."""
        t = time.monotonic_ns() if t_ns is None else int(t_ns)
        self._write(topic, schema_name, data, t, t)

    def write_metadata(self, name: str, data: dict[str, Any]) -> None:
        """An MCAP metadata record (e.g. the effective config as TOML), outside the chunks."""
        with self._lock:
            if self._closed:
                raise DataError(f"{self.path}: writer is closed")
            self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_attachment(self, name: str, media_type: str, data: bytes, t_ns: int | None = None) -> None:
        """An MCAP attachment (the final model as PLY, the arm's URDF), outside the chunks."""
        t = self.file_time(time.monotonic_ns() if t_ns is None else t_ns)
        with self._lock:
            if self._closed:
                raise DataError(f"{self.path}: writer is closed")
            self._mcap.add_attachment(create_time=time.time_ns(), log_time=t, name=name, media_type=media_type,
                                      data=data)


def _json_bytes(topic: str, obj: Any) -> bytes:
    if not isinstance(obj, dict):
        raise DataError(f"{topic}: JSON messages must be objects, got {type(obj).__name__}")
    return json.dumps(_jsonable(obj), separators=(",", ":")).encode()


def _fisheye_dict(cam: Any) -> dict[str, Any]:
    return {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "k": list(cam.k)}
