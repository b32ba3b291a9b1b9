"""Posed sim captures as session MCAPs, and the cached default scene of ``make demo``.

A capture of N training views and E held-out evaluation views (34 by default, as in the paper):

- training views: poses on the paper's sphere around the object (``planning``: r in
  [radius_min_m, radius_max_m], polar angle from vertical up to ``polar_max_deg``, optical axis
  through the object centre, image x horizontal), kept only when the Gen3 reaches them (IK,
  limits, table clearance: ``nbs_edge.planning.candidates``). For view i (sequence i) it records,
  at log time t_i, the arm state (``/arm/<arm>/joint_states``, ``/tf`` base -> ``<arm>/tcp``) and, 1 ms
  later, the sensor frame (``/camera/<cam>/color|depth|calibration``, ``/tf`` base -> ``<cam>`` with
  the *reported*, noisy pose), exactly what the live sim gives for frame i at that arm pose;
- ground truth (never read by training) under ``/gt``: the exact colour/depth and true pose of
  each training view (``/gt/camera/<cam>/color|depth``, ``/gt/tf``), ``/gt/camera/<cam>/instances``
  (uint16) and ``object_mask`` (uint8 0/1), and one ``/gt/views`` JSON per view (sequence, split,
  prior-sim seed, true pose);
- evaluation views: the same ground-truth topics under ``/gt/eval`` (sequences N..N+E-1), poses
  from the same sphere (not required to be reachable).

Depth is stored as 32FC1, so sensor depth (already quantised to mm) and exact ground truth both
survive bit for bit; replay through ``McapReplayCamera`` returns the live sim's frames. The sim
mono-depth and masks are not stored: they are a deterministic function of ``/gt`` (instances,
depth) and the view seed in ``/gt/views`` (:func:`view_truth_from_capture`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
from nbs_edge.recording import topics
from nbs_edge.recording.writer import SessionWriter
from nbs_edge.sims.assets import cache_dir
from nbs_edge.sims.view_truth import ViewTruth
from nbs_edge.sims.world import SimWorld

FORMAT_VERSION = 1
DEFAULT_EVAL_VIEWS = 34
DEFAULT_TRAIN_VIEWS = 50  # the default capture: candidates enough for the replay arm
VIEW_PERIOD_NS = 100_000_000
FRAME_AFTER_STATE_NS = 1_000_000
GT = topics.GT_PREFIX
GT_EVAL = f"{topics.GT_PREFIX}/eval"
VIEWS_TOPIC = f"{topics.GT_PREFIX}/views"
PREVIEW_VIEWS = 6


@dataclass(frozen=True)
class CapturePlan:
    """Poses of one capture: training joints q [N, 7], true camera poses [N, 4, 4], eval poses [E, 4, 4]."""

    q: np.ndarray
    T_base_tcp: np.ndarray
    T_base_camera: np.ndarray
    T_eval: np.ndarray


@dataclass(frozen=True)
class CaptureSummary:
    path: Path
    scene: str
    seed: int
    train_views: int
    eval_views: int
    seconds: float
    meta: dict[str, str]


def plan_capture(cfg: NbsConfig, n_views: int, n_eval: int, seed: int, kinematics: object | None = None) -> CapturePlan:
    """Reachable training poses and eval poses on the sphere around ``cfg.scene.object_center``."""
    from nbs_edge.planning.candidates import CandidateGenerator, sample_camera_poses

    if n_views < 1 or n_eval < 0:
        raise DataError(f"capture: need at least 1 training view and >= 0 eval views, got {n_views}, {n_eval}")
    import torch

    from nbs_edge.planning.kinematics import Gen3Kinematics

    kin = kinematics or Gen3Kinematics(cfg.planning)
    gen = CandidateGenerator(kin, cfg.planning, np.asarray(cfg.hand_eye.T_tcp_camera))  # type: ignore[arg-type]
    rng = np.random.default_rng([seed, 0xCAB])
    center = np.asarray(cfg.scene.object_center, dtype=np.float64)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batched IK is tiny: one thread is ~30x faster than two on a loaded 2-core box
    try:
        found = gen.generate(center, n_views, rng, max_rounds=20)
    finally:
        torch.set_num_threads(threads)
    if len(found) < n_views:
        raise DataError(f"capture: only {len(found)} of {n_views} sampled views are reachable by the arm "
                        f"(planning radius/polar/azimuth ranges around {center.tolist()})")
    q = np.stack([c.q for c in found])
    T_tcp = gen.kin.fk(q)
    T_cam = T_tcp @ gen.T_tcp_camera
    T_eval = sample_camera_poses(center, cfg.planning, n_eval, np.random.default_rng([seed, 0xE7A1]))
    return CapturePlan(q, T_tcp, T_cam, T_eval)


def _with_seed(cfg: NbsConfig, scene: str | None, seed: int | None) -> NbsConfig:
    cfg = cfg.model_copy(deep=True)
    if scene is not None:
        cfg.scene.name = scene
    if seed is not None:
        cfg.scene.seed = seed
    return cfg


def _write_truth(w: SessionWriter, view_truth_frame: object, truth: object, cam: str, prefix: str,
                 seq: int, t_ns: int) -> None:
    fid = topics.frame_id(cam, prefix)
    w.write_rgbd(view_truth_frame, cam, prefix=prefix)  # type: ignore[arg-type]
    w.write_image(topics.camera_topic(cam, "instances", prefix), truth.instances.astype(np.uint16),  # type: ignore[attr-defined]
                  t_ns, fid, seq)
    w.write_image(topics.camera_topic(cam, "object_mask", prefix), truth.object_mask.astype(np.uint8),  # type: ignore[attr-defined]
                  t_ns, fid, seq)


def write_capture(cfg: NbsConfig, out: str | Path, n_views: int, n_eval: int = DEFAULT_EVAL_VIEWS,
                  scene: str | None = None, seed: int | None = None, progress: bool = True,
                  kinematics: object | None = None, preview: str | Path | None = None) -> CaptureSummary:
    """Render and record a capture (see module docstring). ``scene``/``seed`` override ``cfg.scene``.

    ``preview``: also write a PNG contact sheet of the first training views (colour, sensor depth, instances).
    """
    t_start = time.perf_counter()
    cfg = _with_seed(cfg, scene, seed)
    world = SimWorld(cfg)
    plan = plan_capture(cfg, n_views, n_eval, cfg.scene.seed, kinematics)
    cam, arm = cfg.camera.id, cfg.arm.id
    rec_cfg = cfg.recording.model_copy(update={"depth_encoding": "32FC1"})
    meta = {"scene": world.scene.name, "seed": str(world.scene.seed), "width": str(cfg.camera.width),
            "height": str(cfg.camera.height), "train_views": str(n_views), "eval_views": str(n_eval),
            "camera_id": cam, "arm_id": arm, "format_version": str(FORMAT_VERSION),
            "object_center": json.dumps(list(cfg.scene.object_center)), **world.scene.meta}
    out = Path(out)
    total = n_views + n_eval
    shown: list = []
    with SessionWriter(out, rec_cfg, metadata={"kind": "sim_capture"}) as w, _progress(progress, total) as advance:
        w.write_metadata("sim_capture", meta)
        for i in range(total):
            t = (i + 1) * VIEW_PERIOD_NS
            train = i < n_views
            if train:
                w.write_arm_state(ArmState(plan.q[i].copy(), plan.T_base_tcp[i].copy(), ArmMode.IDLE,
                                           Provenance(arm, i, t)), arm)
            T_true = plan.T_base_camera[i] if train else plan.T_eval[i - n_views]
            t_frame = t + FRAME_AFTER_STATE_NS
            view = world.camera_view(i, T_true, cam, Provenance(cam, i, t_frame))
            if train:
                w.write_rgbd(view.frame, cam)
                if preview is not None and len(shown) < PREVIEW_VIEWS:
                    shown.append(view)
            _write_truth(w, view.truth_frame(), view.truth, cam, GT if train else GT_EVAL, i, t_frame)
            w.write_json(VIEWS_TOPIC, {"seq": i, "split": "train" if train else "eval",
                                       "prior_seed": view.view.seed, "T_base_camera": view.T_base_camera_true},
                         t_frame, schema_name="nbs.SimView", seq=i)
            advance()
    if preview is not None:
        write_preview(shown, preview)
    return CaptureSummary(out, world.scene.name, world.scene.seed, n_views, n_eval,
                          time.perf_counter() - t_start, meta)


def write_preview(views: list, path: str | Path) -> Path:
    """PNG contact sheet: one column per view; rows sensor colour, sensor depth, ground-truth instances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(len(views), 1)
    fig, axes = plt.subplots(3, n, figsize=(2.4 * n, 6.0), squeeze=False)
    for i, v in enumerate(views):
        axes[0, i].imshow(v.frame.color)
        axes[0, i].set_title(f"view {v.frame.provenance.seq}", fontsize=8)
        axes[1, i].imshow(np.where(v.frame.depth > 0, v.frame.depth, np.nan), cmap="viridis")
        axes[2, i].imshow(v.truth.instances, cmap="tab20", interpolation="nearest")
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    for row, label in enumerate(("colour", "sensor depth", "instances")):
        axes[row, 0].set_ylabel(label, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


class _progress:
    """A rich progress bar (or nothing) yielding an advance() callable."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled, self.total = enabled, total
        self._bar = None

    def __enter__(self):  # noqa: ANN204 - returns the advance callable
        if not self.enabled:
            return lambda: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._bar = Progress(TextColumn("sim capture"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        self._bar.start()
        task = self._bar.add_task("views", total=self.total)
        return lambda: self._bar.advance(task)  # type: ignore[union-attr]

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def view_truth_from_capture(reader: object, camera_id: str, seq: int | None = None, split: str = "train",
                            t_ns: int | None = None) -> ViewTruth:
    """The :class:`ViewTruth` of one view of a capture (for SimMonoDepth / SimMaskGenerator on replay).

    ``reader``: an open ``nbs_edge.recording.reader.SessionReader``. Name the view by its recorded
    sequence ``seq`` or by the log time ``t_ns`` of its frame (a replayed frame's ``t_device_ns``).
    """
    from nbs_edge.recording import codec

    where = getattr(reader, "path", "capture")
    prefix = GT if split == "train" else GT_EVAL
    found = None
    for t, msg in reader.json_messages(VIEWS_TOPIC):  # type: ignore[attr-defined]
        if (seq is not None and int(msg["seq"]) == seq) or (t_ns is not None and t == t_ns):
            found = (t, msg)
            break
    if found is None:
        raise DataError(f"{where}: no view {seq if t_ns is None else f'at {t_ns} ns'} in {VIEWS_TOPIC}")
    t, msg = found
    frame = reader.rgbd_frame_at(camera_id, t, prefix)  # type: ignore[attr-defined]
    images = {}
    for name in ("instances", "object_mask"):
        topic = topics.camera_topic(camera_id, name, prefix)
        m = next(iter(reader.messages([topic], t, t + 1)), None)  # type: ignore[attr-defined]
        if m is None:
            raise DataError(f"{where}: no {topic} for view {msg['seq']}")
        images[name] = codec.decode_raw(m.data, topic)[0]
    return ViewTruth(frame.depth, images["instances"].astype(np.int32), images["object_mask"].astype(bool),
                     int(msg["prior_seed"]))


# --------------------------------------------------------------------------- default capture


def _cache_key(cfg: NbsConfig, n_views: int, n_eval: int) -> str:
    parts = {k: getattr(cfg, k).model_dump(mode="json") for k in ("scene", "sim", "hand_eye", "planning")}
    parts["camera"] = [cfg.camera.id, cfg.camera.width, cfg.camera.height]
    parts["arm"] = cfg.arm.id
    parts["views"] = [n_views, n_eval, FORMAT_VERSION]
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def default_capture(cfg: NbsConfig, n_views: int = DEFAULT_TRAIN_VIEWS, n_eval: int = DEFAULT_EVAL_VIEWS,
                    progress: bool = True, kinematics: object | None = None) -> Path:
    """The capture of ``cfg.scene`` for the demo: made on first use, then read from the cache folder.

    The file is ``<cache>/captures/<scene>-<key>.mcap`` (``$NBS_EDGE_CACHE`` or ``~/.cache/nbs-edge``);
    the key hashes everything that changes its content. Written to a temporary name and renamed.
    """
    folder = cache_dir() / "captures"
    path = folder / f"{cfg.scene.name}-{_cache_key(cfg, n_views, n_eval)}.mcap"
    if path.is_file() and path.stat().st_size > 0:
        return path
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write_capture(cfg, tmp, n_views, n_eval, progress=progress, kinematics=kinematics)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
