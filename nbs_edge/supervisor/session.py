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
``/priors/<id>/depth_confidence``, 32FC1), the object mask (``/priors/<id>/object_mask``, mono8) and a
``/views`` record joining them by sequence
(with the view's kind and the training step it joined at). No secret is ever written here: resume
takes the arm's credentials from the environment or from the original config file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.errors import ConfigError, DataError
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.recording import SessionReader, SessionWriter
from nbs_edge.splat.views import TrainingView
from nbs_edge.storage import atomic_write_text

VIEWS_TOPIC = "/views"
MCAP_MAGIC_BYTES = 8  # a shorter file holds nothing (a write that failed before the magic, e.g. disk full)


def priors_topic(camera_id: str, name: str) -> str:
    return f"/priors/{camera_id}/{name}"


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
