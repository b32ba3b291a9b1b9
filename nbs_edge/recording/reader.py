"""SessionReader: typed access to a session MCAP, finished or truncated."""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Message

from nbs_edge.errors import DataError, MissingTopicsError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance, RgbdFrame, TactileFrame
from nbs_edge.recording import codec, topics
from nbs_edge.recording.layout import (
    ChunkRef,
    Damage,
    Layout,
    chunk_index_counts,
    open_layout,
    read_chunk,
    read_loose,
)
from nbs_edge.recording.schemas import PROTOBUF_TYPES


@dataclass(frozen=True)
class RecordedMessage:
    """One message as stored: raw bytes plus its channel's topic and schema.

    ``log_time_ns`` is the host time on the monotonic clock the recording was made with (the file's
    wall-clock log_time minus its clock offset), ``publish_time_ns`` the device time (= log_time_ns
    when the device had no clock); ``file_log_time_ns`` / ``file_publish_time_ns`` are the stored values.
    """

    topic: str
    schema_name: str
    encoding: str  # "protobuf" or "json"
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    channel_id: int = 0  # the channel id in the file
    file_log_time_ns: int = 0
    file_publish_time_ns: int = 0

    def decode(self) -> Any:
        """The protobuf message (Foxglove types) or the JSON object."""
        what = f"{self.topic} @ {self.log_time_ns}"
        if self.encoding == "json":
            try:
                return json.loads(self.data)
            except ValueError as exc:
                raise DataError(f"{what}: invalid JSON ({exc})") from None
        cls = PROTOBUF_TYPES.get(self.schema_name)
        if cls is None:
            raise DataError(f"{what}: no decoder for schema {self.schema_name!r}")
        return codec._parse(cls, self.data, what)

    @property
    def key(self) -> tuple[int, int]:
        """(log_time, sequence): joins the messages of one write_rgbd / write_arm_state call."""
        return (self.log_time_ns, self.sequence)

    def provenance(self, device_id: str) -> Provenance:
        device_t = None if self.publish_time_ns == self.log_time_ns else self.publish_time_ns
        return Provenance(device_id=device_id, seq=self.sequence, t_host_ns=self.log_time_ns, t_device_ns=device_t)


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema_name: str
    encoding: str
    count: int


@dataclass(frozen=True)
class PoseRecord:
    parent: str
    child: str
    T: np.ndarray  # [4, 4] T_parent_child
    t_ns: int
    sequence: int


class SessionReader:
    """Opens an MCAP (ours or any valid one). ``complete``: a finished file; otherwise the readable chunks
    and messages of a truncated or unfinished one (``recovered`` messages; ``layout.tail_lost`` says
    whether messages after them are missing).

    Corrupt input raises DataError naming the file and offset; with ``skip_corrupt`` a corrupt chunk is
    skipped instead and listed in ``layout.damage`` (with the messages it held, where the file's message
    indexes say). :meth:`verify` checks every chunk's CRC. Use as a context manager or call close().
    """

    def __init__(self, path: str | Path, skip_corrupt: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"{self.path}: recording not found")
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        try:
            self.layout: Layout = open_layout(self.path, self._f, skip_corrupt)
        except BaseException:
            self._f.close()
            raise
        self.skip_corrupt = skip_corrupt
        self.clock_offset_ns = _clock_offset(self.layout)
        self._cache: tuple[int, list[Message]] | None = None
        self._verified = not self.layout.indexed  # a scan has read (and CRC-checked) every chunk already
        self.partial_readings = 0  # readings skipped because corrupt chunks took some of their messages

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._f.close()

    # ------------------------------------------------------------------ summary

    @property
    def complete(self) -> bool:
        return self.layout.complete

    @property
    def damage(self) -> list[Damage]:
        return self.layout.damage

    def verify(self) -> list[Damage]:
        """Read every chunk and check its CRC; the damage found (also kept in ``layout.damage``)."""
        if not self._verified:
            for ref in self.layout.chunks:
                try:
                    read_chunk(self.path, self._f, ref)
                except DataError as exc:
                    self._record_damage(ref, exc)
            self._verified = True
        return self.layout.damage

    def _record_damage(self, ref: ChunkRef, exc: DataError) -> None:
        reason = str(exc).split(": ", 2)[-1]
        self.layout.add_damage(Damage(ref.offset, ref.length, f"chunk fails its CRC or does not decode ({reason})",
                                      chunk_index_counts(self._f, ref)))

    @property
    def recovered(self) -> int:
        """Messages readable: all of them for a finished file, those of the complete chunks otherwise."""
        return self.layout.message_count

    @property
    def lost_bytes(self) -> int:
        return 0 if self.complete else self.layout.size - self.layout.valid_until

    @property
    def stop_reason(self) -> str:
        return self.layout.stop_reason

    @property
    def message_count(self) -> int:
        return self.layout.message_count

    def _topic_channels(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        for cid, ch in self.layout.channels.items():
            out.setdefault(ch.topic, []).append(cid)
        return out

    def topics(self) -> list[str]:
        return sorted(self._topic_channels())

    def topic_info(self) -> list[TopicInfo]:
        infos = []
        for topic, cids in sorted(self._topic_channels().items()):
            ch = self.layout.channels[cids[0]]
            schema = self.layout.schemas.get(ch.schema_id)
            infos.append(TopicInfo(topic, schema.name if schema else "", ch.message_encoding,
                                   sum(self.layout.counts.get(c, 0) for c in cids)))
        return infos

    def count(self, topic: str) -> int:
        return sum(self.layout.counts.get(c, 0) for c in self._topic_channels().get(topic, []))

    @property
    def time_span_ns(self) -> tuple[int, int]:
        """(first, last) log time in ns (monotonic host time, as messages give it); (0, 0) for an empty recording."""
        if self.layout.start_ns == self.layout.end_ns == 0:
            return (0, 0)
        return (self.layout.start_ns - self.clock_offset_ns, self.layout.end_ns - self.clock_offset_ns)

    @property
    def wall_time_span_ns(self) -> tuple[int, int]:
        """(first, last) log time as stored (wall-clock UTC ns for files of this version)."""
        return (self.layout.start_ns, self.layout.end_ns)

    @property
    def duration_s(self) -> float:
        a, b = self.time_span_ns
        return (b - a) * 1e-9

    @property
    def schemas(self) -> dict[str, str]:
        """Schema name -> schema encoding."""
        return {s.name: s.encoding for s in self.layout.schemas.values()}

    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self.layout.metadata}

    def require_topics(self, required: Iterable[str]) -> None:
        """MissingTopicsError listing every required topic that has no message."""
        missing = [t for t in required if self.count(t) == 0]
        if missing:
            raise MissingTopicsError(str(self.path), missing)

    # ------------------------------------------------------------------ raw messages

    def _chunk_messages(self, ref: ChunkRef) -> list[Message]:
        if self._cache is not None and self._cache[0] == ref.offset:
            return self._cache[1]
        try:
            msgs = read_chunk(self.path, self._f, ref)
        except DataError as exc:
            if not self.skip_corrupt:
                raise
            self._record_damage(ref, exc)
            msgs = []
        self._cache = (ref.offset, msgs)
        return msgs

    def messages(self, topics_: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RecordedMessage]:
        """Messages in log-time order (file order for equal times); end_ns is exclusive."""
        by_topic = self._topic_channels()
        wanted: set[int] | None = None
        if topics_ is not None:
            wanted = {c for t in topics_ for c in by_topic.get(t, [])}
            if not wanted:
                return
        lo = -1 if start_ns is None else start_ns + self.clock_offset_ns
        hi = None if end_ns is None else end_ns + self.clock_offset_ns

        def keep(m: Message) -> bool:
            return (wanted is None or m.channel_id in wanted) and m.log_time >= lo and (hi is None or m.log_time < hi)

        chunks = [c for c in self.layout.chunks
                  if c.end_ns >= lo and (hi is None or c.start_ns < hi)
                  and (wanted is None or c.channel_ids is None or c.channel_ids & wanted)]
        chunks.sort(key=lambda c: (c.start_ns, c.offset))
        # loose messages (unchunked files) are read when their turn comes: only their refs are in memory
        heap: list[tuple[int, int, int, Any]] = [
            (r.log_time, r.offset, 0, r) for r in self.layout.loose
            if (wanted is None or r.channel_id in wanted) and r.log_time >= lo and (hi is None or r.log_time < hi)]
        heapq.heapify(heap)
        i = 0
        while i < len(chunks) or heap:
            while i < len(chunks) and (not heap or chunks[i].start_ns <= heap[0][0]):
                ref = chunks[i]
                for pos, m in enumerate(self._chunk_messages(ref)):
                    if keep(m):
                        heapq.heappush(heap, (m.log_time, ref.offset, pos, m))
                i += 1
            if heap:
                item = heapq.heappop(heap)[3]
                yield self._wrap(item if isinstance(item, Message) else read_loose(self.path, self._f, item))

    def _wrap(self, m: Message) -> RecordedMessage:
        ch = self.layout.channels.get(m.channel_id)
        if ch is None:
            raise DataError(f"{self.path}: message on unknown channel {m.channel_id} at log time {m.log_time}")
        schema = self.layout.schemas.get(ch.schema_id)
        log = m.log_time - self.clock_offset_ns
        pub = log if m.publish_time == m.log_time else m.publish_time
        return RecordedMessage(ch.topic, schema.name if schema else "", ch.message_encoding, log, pub, m.sequence,
                               m.data, m.channel_id, m.log_time, m.publish_time)

    def json_messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """(log_time_ns, object) of a JSON topic."""
        for m in self.messages([topic]):
            yield m.log_time_ns, m.decode()

    # ------------------------------------------------------------------ typed readings

    def _partial(self, problem: str) -> None:
        """A reading missing some of its messages: expected after skipped corrupt chunks, else an error."""
        if not self.layout.corrupt_chunks:
            raise DataError(problem)
        self.partial_readings += 1

    def poses(self, prefix: str = "", child: str | None = None) -> Iterator[PoseRecord]:
        """Every FrameTransform on ``<prefix>/tf`` (optionally of one child frame)."""
        for m in self.messages([topics.tf(prefix)]):
            parent, ch, T = codec.decode_transform(m.data, f"{self.path}: {m.topic} @ {m.log_time_ns}")
            if child is None or ch == child:
                yield PoseRecord(parent, ch, T, m.log_time_ns, m.sequence)

    def camera_poses(self, camera_id: str, prefix: str = "") -> Iterator[PoseRecord]:
        """The poses the frames of a camera were taken at (``<prefix>/camera/<id>/pose``; files of earlier
        versions: ``<prefix>/tf`` base -> camera)."""
        yield from self._reading_poses(topics.camera_pose(camera_id, prefix), topics.tf(prefix),
                                       topics.frame_id(camera_id, prefix))

    def _reading_poses(self, pose_topic: str, tf_topic: str, fid: str) -> Iterator[PoseRecord]:
        if self._pose_source(pose_topic, tf_topic) == pose_topic:
            for m in self.messages([pose_topic]):
                parent, T = codec.decode_pose(m.data, f"{self.path}: {m.topic} @ {m.log_time_ns}")
                yield PoseRecord(parent, fid, T, m.log_time_ns, m.sequence)
            return
        for p in self.poses(child=fid, prefix=tf_topic[: -len(topics.TF)]):
            if p.parent == topics.BASE_FRAME:
                yield p

    def _pose_source(self, pose_topic: str, tf_topic: str) -> str:
        """The topic the reading poses are on: the pose topic, or /tf for files of earlier versions."""
        return pose_topic if self.count(pose_topic) or not self.count(tf_topic) else tf_topic

    def _pose_of(self, m: RecordedMessage, fid: str, what: str) -> np.ndarray | None:
        """The reading pose a message carries: a PoseInFrame, or (files of earlier versions) a /tf
        base -> ``fid`` transform; None for other /tf messages."""
        if m.schema_name == "foxglove.PoseInFrame":
            return codec.decode_pose(m.data, what)[1]
        parent, child, T = codec.decode_transform(m.data, what)
        return T if child == fid and parent == topics.BASE_FRAME else None

    def rgbd_frames(self, camera_id: str, prefix: str = "", start_ns: int | None = None,
                    end_ns: int | None = None) -> Iterator[RgbdFrame]:
        """RgbdFrames of one camera (colour, depth, calibration and /tf pose joined on log time + sequence)."""
        color_t = topics.camera_color(camera_id, prefix)
        depth_t = topics.camera_depth(camera_id, prefix)
        calib_t = topics.camera_calibration(camera_id, prefix)
        pose_t = self._pose_source(topics.camera_pose(camera_id, prefix), topics.tf(prefix))
        fid = topics.frame_id(camera_id, prefix)
        self.require_topics([color_t, depth_t, calib_t])
        parts: dict[tuple[int, int], dict[str, Any]] = {}
        for m in self.messages([color_t, depth_t, calib_t, pose_t], start_ns, end_ns):
            what = f"{self.path}: {m.topic} @ {m.log_time_ns}"
            if m.topic == pose_t:
                T = self._pose_of(m, fid, what)
                if T is not None:
                    parts.setdefault(m.key, {})["pose"] = T
                continue
            slot = parts.setdefault(m.key, {})
            if m.topic == calib_t:
                slot["calib"] = codec.decode_calibration(m.data, what)
            elif m.topic == depth_t:
                slot["depth"] = codec.decode_depth(m.data, what)
            else:
                slot = parts.pop(m.key, {})
                if "calib" not in slot or "depth" not in slot:
                    self._partial(f"{what}: colour without matching depth/calibration (same log time and sequence)")
                    continue
                color, _ = codec.decode_compressed(m.data, what)
                if color.ndim != 3:
                    raise DataError(f"{what}: colour image is not 3-channel")
                yield RgbdFrame(color=color, depth=slot["depth"], intrinsics=slot["calib"],
                                provenance=m.provenance(camera_id), T_base_camera=slot.get("pose"))
                for k in [k for k in parts if k < m.key]:  # leftovers of frames without colour
                    del parts[k]

    def rgbd_frame_at(self, camera_id: str, t_ns: int, prefix: str = "") -> RgbdFrame:
        """The frame recorded with log time ``t_ns`` exactly."""
        for frame in self.rgbd_frames(camera_id, prefix, t_ns, t_ns + 1):
            return frame
        raise DataError(f"{self.path}: no frame of camera {camera_id} at log time {t_ns}")

    def frame_times(self, camera_id: str, prefix: str = "") -> list[int]:
        """Log times of every colour frame of a camera."""
        return [m.log_time_ns for m in self.messages([topics.camera_color(camera_id, prefix)])]

    def arm_states(self, arm_id: str) -> Iterator[ArmState]:
        """ArmStates: joint_states joined with the /tf base-><arm>/tcp pose and /arm/<id>/status."""
        js_t, status_t = topics.arm_joint_states(arm_id), topics.arm_status(arm_id)
        tcp = topics.tcp_frame(arm_id)
        pose_t = self._pose_source(topics.arm_tcp_pose(arm_id), topics.TF)
        self.require_topics([js_t, pose_t])
        parts: dict[tuple[int, int], dict[str, Any]] = {}
        for m in self.messages([js_t, status_t, pose_t]):
            what = f"{self.path}: {m.topic} @ {m.log_time_ns}"
            if m.topic == pose_t:
                T = self._pose_of(m, tcp, what)
                if T is not None:
                    parts.setdefault(m.key, {})["pose"] = T
            elif m.topic == status_t:
                parts.setdefault(m.key, {})["status"] = m.decode()
            else:
                slot = parts.pop(m.key, {})
                if "pose" not in slot:
                    self._partial(f"{what}: joint state without a {pose_t} pose (same log time and sequence)")
                    continue
                status = slot.get("status", {})
                try:
                    mode = ArmMode(status.get("mode", ArmMode.IDLE))
                except ValueError:
                    raise DataError(f"{what}: unknown arm mode {status.get('mode')!r}") from None
                yield ArmState(joint_positions=codec.decode_joint_states(m.data, what), T_base_tcp=slot["pose"],
                               mode=mode, provenance=m.provenance(status.get("device_id", arm_id)),
                               faults=tuple(status.get("faults", ())))
                for k in [k for k in parts if k < m.key]:
                    del parts[k]

    def tactile_frames(self, sensor_id: str, prefix: str = "", start_ns: int | None = None,
                       end_ns: int | None = None) -> Iterator[TactileFrame]:
        img_t, meta_t = topics.tactile_image(sensor_id, prefix), topics.tactile_meta(sensor_id, prefix)
        pose_t = self._pose_source(topics.tactile_pose(sensor_id, prefix), topics.tf(prefix))
        fid = topics.frame_id(sensor_id, prefix)
        self.require_topics([img_t])
        parts: dict[tuple[int, int], dict[str, Any]] = {}
        for m in self.messages([img_t, meta_t, pose_t], start_ns, end_ns):
            what = f"{self.path}: {m.topic} @ {m.log_time_ns}"
            if m.topic == pose_t:
                T = self._pose_of(m, fid, what)
                if T is not None:
                    parts.setdefault(m.key, {})["pose"] = T
            elif m.topic == meta_t:
                parts.setdefault(m.key, {})["meta"] = m.decode()
            else:
                slot = parts.pop(m.key, {})
                meta = slot.get("meta", {})
                cam = meta.get("camera")
                image, _ = codec.decode_compressed(m.data, what)
                yield TactileFrame(image=image, calibration_id=str(meta.get("calibration_id", "")),
                                   provenance=m.provenance(meta.get("device_id", sensor_id)),
                                   camera=None if cam is None else FisheyeCamera(
                                       cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"],
                                       tuple(cam["k"])),
                                   T_base_sensor=slot.get("pose"))
                for k in [k for k in parts if k < m.key]:
                    del parts[k]

    def images(self, topic: str) -> Iterator[tuple[int, np.ndarray]]:
        """(log_time_ns, array) of a RawImage or CompressedImage topic (masks, instance ids, ...)."""
        for m in self.messages([topic]):
            what = f"{self.path}: {m.topic} @ {m.log_time_ns}"
            if m.schema_name == "foxglove.CompressedImage":
                yield m.log_time_ns, codec.decode_compressed(m.data, what)[0]
            else:
                yield m.log_time_ns, codec.decode_raw(m.data, what)[0]


def _clock_offset(layout: Layout) -> int:
    """wall - monotonic of the recording (its ``clock`` metadata record); 0 for files without one."""
    for m in layout.metadata:
        if m.name == "clock":
            try:
                return int(m.metadata.get("wall_minus_monotonic_ns", 0))
            except ValueError:
                return 0
    return 0
