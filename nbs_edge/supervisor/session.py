"""The session folder of one run and what resume needs from it.

Layout::

    DIR/config.toml          the effective config of the run
    DIR/session.mcap         everything recorded (a resumed run appends session.resume-<k>.mcap)
    DIR/state.json           step, views, schedule, finished flag (rewritten atomically, from the first view on)
    DIR/checkpoints/last.pt  latest checkpoint (model, optimizer, strategy, RNG, step, views, schedule)
    DIR/checkpoints/prev.pt  the checkpoint before it (resume falls back to it when last.pt is damaged)
    DIR/model.ply            final model (3DGS PLY)
    DIR/metrics.json         held-out metrics and run figures
    DIR/report/*.png         figures

Every added view is recorded with the data the trainer used, so a killed run can rebuild views
added after its last checkpoint: the frame (``/camera/<id>/...``), the per-mask aligned depth and
the globally aligned depth and its confidence (``/priors/<id>/depth``, ``/priors/<id>/depth_global``,
``/priors/<id>/depth_confidence``, 32FC1), the object mask (``/priors/<id>/object_mask``, mono8) and a ``/views`` record joining them by sequence
(with the view's kind and the training step it joined at). Every added touch likewise: the tactile frame
(``/tactile/<id>/image``), its radial depth and no-contact reference (``/tactile/<id>/radial_depth``,
``.../reference_depth``, 32FC1), the touch-camera depth and valid mask (``.../touch_depth``, ``.../touch_valid``),
the contact points with their normals in the base frame (``.../contact_points``, PointCloud) and a
``/touch_views`` record joining them by sequence (touch-camera pose and intrinsics, sensor and arm pose,
the join step). No secret is ever written here: resume takes the arm's credentials from the environment
or from the original config file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.errors import ConfigError, DataError
from nbs_edge.hal.readings import RgbdFrame, TactileFrame
from nbs_edge.recording import SessionReader, SessionWriter
from nbs_edge.splat.views import TrainingView
from nbs_edge.storage import atomic_write_text
from nbs_edge.touch.supervision import ContactSeeds, depth_view

VIEWS_TOPIC = "/views"
TOUCH_VIEWS_TOPIC = "/touch_views"
MCAP_MAGIC_BYTES = 8  # a shorter file holds nothing (a write that failed before the magic, e.g. disk full)


def priors_topic(camera_id: str, name: str) -> str:
    return f"/priors/{camera_id}/{name}"


def tactile_topic(sensor_id: str, name: str) -> str:
    return f"/tactile/{sensor_id}/{name}"


@dataclass(frozen=True)
class SessionPaths:
    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.toml"

    @property
    def state(self) -> Path:
        return self.root / "state.json"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoints" / "last.pt"

    @property
    def previous_checkpoint(self) -> Path:
        return self.root / "checkpoints" / "prev.pt"

    @property
    def ply(self) -> Path:
        return self.root / "model.ply"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.json"

    @property
    def report(self) -> Path:
        return self.root / "report"

    def recordings(self) -> list[Path]:
        """session.mcap then the resumed continuations, in order."""
        extra = sorted(self.root.glob("session.resume-*.mcap"), key=lambda p: int(p.stem.rsplit("-", 1)[1]))
        first = self.root / "session.mcap"
        return ([first] if first.exists() else []) + extra

    def next_recording(self) -> Path:
        """The file this run records to: session.mcap, else the next continuation; a trailing
        continuation that holds nothing at all (shorter than the MCAP magic) is reused, never skipped."""
        existing = self.recordings()
        if not existing:
            return self.root / "session.mcap"
        last = existing[-1]
        if len(existing) > 1 and last.stat().st_size < MCAP_MAGIC_BYTES:
            return last
        return self.root / f"session.resume-{int(last.stem.rsplit('-', 1)[1]) + 1 if len(existing) > 1 else 1}.mcap"

    def make(self) -> None:
        self.report.mkdir(parents=True, exist_ok=True)
        self.checkpoint.parent.mkdir(parents=True, exist_ok=True)


def write_state(paths: SessionPaths, state: dict[str, Any]) -> None:
    """Atomic rewrite of state.json (StorageFullError on a full disk, the old file kept)."""
    atomic_write_text(paths.state, json.dumps(state, indent=2), what="session state")


def read_state(paths: SessionPaths) -> dict[str, Any]:
    """state.json of a session; ConfigError when ``paths.root`` is not a session folder (a wrong
    ``--resume`` argument), DataError when the file is damaged."""
    if not paths.root.is_dir():
        raise ConfigError(f"{paths.root}: no such session folder")
    if not paths.state.is_file():
        raise ConfigError(f"{paths.root}: not a session folder (no state.json)")
    try:
        state = json.loads(paths.state.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{paths.state}: damaged state file: {exc}") from None
    if not isinstance(state, dict):
        raise DataError(f"{paths.state}: damaged state file: not a JSON object")
    return state


def newest_session(runs_dir: Path) -> Path | None:
    """The most recently started session folder (one with a state.json) under ``runs_dir``, if any."""
    if not runs_dir.is_dir():
        return None
    found = [p for p in runs_dir.iterdir() if (p / "state.json").is_file()]
    return max(found, key=lambda p: ((p / "state.json").stat().st_mtime_ns, p.name)) if found else None


def record_view(writer: SessionWriter, frame: RgbdFrame, view: TrainingView, camera_id: str, step: int,
                kind: str) -> None:
    """Record an added view (frame, aligned depths, object mask, /views join record) and flush it to disk."""
    t = frame.provenance.t_host_ns
    seq = frame.provenance.seq
    writer.write_rgbd(frame, camera_id)
    if view.depth is not None:
        writer.write_image(priors_topic(camera_id, "depth"), view.depth.numpy().astype(np.float32), t, camera_id, seq)
    if view.mono_depth is not None:
        writer.write_image(priors_topic(camera_id, "depth_global"), view.mono_depth.numpy().astype(np.float32), t,
                           camera_id, seq)
    if view.object_mask is not None:
        writer.write_image(priors_topic(camera_id, "object_mask"), (view.object_mask.numpy() > 0.5).astype(np.uint8),
                           t, camera_id, seq)
    if view.depth_confidence is not None:
        writer.write_image(priors_topic(camera_id, "depth_confidence"),
                           view.depth_confidence.numpy().astype(np.float32), t, camera_id, seq)
    writer.write_json(VIEWS_TOPIC, {"seq": seq, "name": view.name, "step": step, "kind": kind,
                                    "T_world_camera": view.T_world_camera.tolist()}, t, schema_name="nbs.View")
    writer.flush()  # durable before the view joins training: a crash cannot lose a view the model has seen


@dataclass(frozen=True, eq=False)
class RecordedView:
    """A view rebuilt from a recording, with its ``/views`` record: kind ("initial", "nbv") and join step."""

    view: TrainingView
    kind: str
    step: int


def recorded_views(path: Path, camera_id: str) -> list[RecordedView]:
    """Rebuild the views recorded in one session MCAP (a truncated file is read as far as it goes, an
    empty one holds none)."""
    from nbs_edge.recording import codec

    if path.stat().st_size < MCAP_MAGIC_BYTES:
        return []
    out: list[RecordedView] = []
    with SessionReader(path) as reader:
        records = {int(m["seq"]): m for _, m in reader.json_messages(VIEWS_TOPIC)}
        if not records:
            return []
        images: dict[str, dict[int, np.ndarray]] = {}
        for name in ("depth", "depth_global", "object_mask", "depth_confidence"):
            topic = priors_topic(camera_id, name)
            images[name] = {m.sequence: codec.decode_raw(m.data, topic)[0].copy() for m in reader.messages([topic])}
        frames = {f.provenance.seq: f for f in reader.rgbd_frames(camera_id) if f.provenance.seq in records}
        for seq, rec in sorted(records.items()):
            f = frames.get(seq)
            if f is None:  # its frame was in the lost tail of a truncated file
                continue
            mask = images["object_mask"].get(seq)
            view = TrainingView(f.color.astype(np.float32) / 255.0, f.intrinsics,
                                np.asarray(rec["T_world_camera"], dtype=np.float64),
                                depth=images["depth"].get(seq), mono_depth=images["depth_global"].get(seq),
                                object_mask=None if mask is None else mask.astype(np.float32), name=rec["name"],
                                depth_confidence=images["depth_confidence"].get(seq))
            out.append(RecordedView(view, str(rec.get("kind", "nbv")), int(rec.get("step", 0))))
    return out


# --------------------------------------------------------------------------- touches


@dataclass(frozen=True, eq=False)
class TouchToRecord:
    """One touch as it joins training: the tactile frame at rest in contact and what was made of it."""

    frame: TactileFrame
    radial_depth: np.ndarray  # [H, W] m
    reference_depth: np.ndarray  # [H, W] m, the no-contact reference
    view: TrainingView  # depth-only
    seeds: ContactSeeds
    info: dict[str, Any]  # plain values: poses, deformation, candidate, round


def record_touch(writer: SessionWriter, sensor_id: str, touch: TouchToRecord, step: int) -> None:
    """Record an added touch (module docstring) and flush it to disk."""
    f, v = touch.frame, touch.view
    t, seq = f.provenance.t_host_ns, f.provenance.seq
    cam_frame = f"{sensor_id}/touch_camera"
    writer.write_tactile(f, sensor_id)
    writer.write_image(tactile_topic(sensor_id, "radial_depth"), touch.radial_depth.astype(np.float32), t,
                       sensor_id, seq)
    writer.write_image(tactile_topic(sensor_id, "reference_depth"), touch.reference_depth.astype(np.float32), t,
                       sensor_id, seq)
    writer.write_pose("base", cam_frame, v.T_world_camera, t, seq=seq)
    writer.write_image(tactile_topic(sensor_id, "touch_depth"), v.depth.numpy().astype(np.float32), t, cam_frame, seq)
    writer.write_image(tactile_topic(sensor_id, "touch_valid"), v.valid_mask.numpy().astype(np.uint8), t, cam_frame,
                       seq)
    writer.write_point_cloud(tactile_topic(sensor_id, "contact_points"), touch.seeds.points, t,
                             normals=touch.seeds.normals, seq=seq)
    writer.write_json(TOUCH_VIEWS_TOPIC, {**touch.info, "seq": seq, "name": v.name, "step": step,
                                          "T_world_camera": v.T_world_camera.tolist(), "camera": v.camera.to_dict()},
                      t, schema_name="nbs.TouchView")
    writer.flush()  # durable before the touch joins training


@dataclass(frozen=True, eq=False)
class RecordedTouch:
    """A touch rebuilt from a recording: its depth-only view, its contact seeds, the step it joined at."""

    view: TrainingView
    seeds: ContactSeeds
    step: int
    info: dict[str, Any]


def recorded_touches(path: Path, sensor_id: str, sigma_px: float) -> list[RecordedTouch]:
    """Rebuild the touches recorded in one session MCAP (as far as a truncated file goes); the loss weight
    around the contact is recomputed with ``sigma_px`` (``train.losses.touch_sigma_px``)."""
    from nbs_edge.geometry import PinholeCamera
    from nbs_edge.recording import codec

    if path.stat().st_size < MCAP_MAGIC_BYTES:
        return []
    out: list[RecordedTouch] = []
    with SessionReader(path) as reader:
        records = {int(m["seq"]): m for _, m in reader.json_messages(TOUCH_VIEWS_TOPIC)}
        if not records:
            return []
        images: dict[str, dict[int, np.ndarray]] = {}
        for name in ("touch_depth", "touch_valid"):
            topic = tactile_topic(sensor_id, name)
            images[name] = {m.sequence: codec.decode_raw(m.data, topic)[0].copy() for m in reader.messages([topic])}
        topic = tactile_topic(sensor_id, "contact_points")
        clouds = {m.sequence: codec.decode_point_cloud(m.data, topic)[0] for m in reader.messages([topic])}
        for seq, rec in sorted(records.items()):
            depth, valid, cloud = images["touch_depth"].get(seq), images["touch_valid"].get(seq), clouds.get(seq)
            if depth is None or valid is None or cloud is None:  # in the lost tail of a truncated file
                continue
            view = depth_view(depth, valid.astype(bool), PinholeCamera.from_dict(rec["camera"]),
                              np.asarray(rec["T_world_camera"], dtype=np.float64), rec["name"], sigma_px)
            seeds = ContactSeeds(np.stack([cloud[k] for k in ("x", "y", "z")], 1).astype(np.float64),
                                 np.stack([cloud[k] for k in ("nx", "ny", "nz")], 1).astype(np.float64))
            out.append(RecordedTouch(view, seeds, int(rec.get("step", 0)), rec))
    return out
