"""The twins' :class:`~nbs_edge.hal.truth.GroundTruth`: what a simulated or replayed world knows.

- :class:`SimTruth` (``camera.type = "sim"``): the truth of each captured frame from the live
  SimCamera (``ground_truth(seq)``); held-out views rendered exactly at poses sampled on the
  paper's sphere with a fixed seed (the sampler and seed of ``nbs-edge sim capture``); the
  target object's surface sampled from the scene's meshes.
- :class:`ReplayTruth` (``camera.type = "mcap_replay"``): the truth of a replayed frame from the
  capture's ``/gt`` topics (found by its recorded log time, the frame's ``t_device_ns``), held-out
  views from its ``/gt/eval`` split, and the recorded camera poses as the candidate pool.

Held-out views are never trained on; they exist only in twins.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.hal.truth import HeldOutView, PriorModels, TouchTruth, prompt_on_mask
from nbs_edge.priors.views import PriorView
from nbs_edge.recording import topics
from nbs_edge.sims.capture import GT, GT_EVAL, VIEWS_TOPIC, view_truth_from_capture
from nbs_edge.sims.prior_models import sim_prior_models
from nbs_edge.sims.replay_base import replay_path
from nbs_edge.sims.replay_session import ReplaySession
from nbs_edge.sims.sensor_masks import SimMaskGenerator
from nbs_edge.sims.sensor_mono import SimMonoDepth
from nbs_edge.sims.sim_tactile import SimTactile, SimTactileDepth
from nbs_edge.sims.view_truth import ViewTruth
from nbs_edge.sims.world import SimWorld

TOUCH_SURFACE_SAMPLES = 20_000


def sample_surface(objects: list[Any], seed: int, n: int = TOUCH_SURFACE_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted samples of the meshes of ``objects`` (SceneObject): points [n, 3], normals [n, 3]."""
    import trimesh

    mesh = trimesh.util.concatenate([trimesh.Trimesh(o.vertices, o.faces, process=False) for o in objects])
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float64), np.asarray(mesh.face_normals[face], np.float64)


def object_surface(scene: Any) -> np.ndarray:
    """[M, 3] samples of the target objects' surface of ``scene`` (a sims Scene; none: [0, 3])."""
    targets = [o for o in scene.objects if o.is_target]
    return sample_surface(targets, scene.seed + 1)[0] if targets else np.zeros((0, 3))


class SimTruth:
    """Truth of the live sim world seen by ``camera`` (a SimCamera)."""

    available = True

    def __init__(self, cfg: NbsConfig, world: SimWorld, camera: Any) -> None:
        self.cfg = cfg
        self.world = world
        self.camera = camera

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any], camera: Any) -> SimTruth:
        return cls(cfg, SimWorld.shared(cfg, context), camera)

    def _frame_truth(self, seq: int | None) -> ViewTruth:
        if seq is None:
            raise DataError("sim truth: the view carries no source frame sequence")
        return self.camera.ground_truth(seq).view

    def _lookup(self, view: PriorView) -> ViewTruth:
        return self._frame_truth(view.seq)

    def prior_models(self) -> PriorModels:
        return sim_prior_models(self.world.mono, self.world.masks, self._lookup)

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """The operator's click on the object, from its true mask."""
        return prompt_on_mask(self._frame_truth(frame.provenance.seq).object_mask)

    def candidate_pool(self) -> np.ndarray | None:
        """Live sims sample candidates freely (None)."""
        return None

    def heldout_views(self, n: int, seed: int = 0) -> list[HeldOutView]:
        from nbs_edge.planning.candidates import sample_camera_poses

        center = np.asarray(self.cfg.scene.object_center, dtype=np.float64)
        poses = sample_camera_poses(center, self.cfg.planning, n, np.random.default_rng([seed, 0xE7A1]))
        out = []
        for i, T in enumerate(poses):
            r = self.world.render_truth(T)
            out.append(HeldOutView(T.copy(), self.world.camera, r.color_f.copy(), r.depth.copy(),
                                   r.object_mask.copy(), f"heldout-{i}"))
        return out

    def touch_truth(self) -> TouchTruth:
        """Area-weighted samples of every surface and of the target object's surface (seeded by the scene)."""
        scene = self.world.scene
        pts, nrm = sample_surface(scene.objects, scene.seed)
        targets = [o for o in scene.objects if o.is_target]
        obj_pts, obj_nrm = sample_surface(targets, scene.seed + 1) if targets else (np.zeros((0, 3)), np.zeros((0, 3)))
        return TouchTruth(pts, nrm, obj_pts, obj_nrm)

    def tactile_depth(self, sensor: Any) -> SimTactileDepth | None:
        """The simulated depth network of a SimTactile twin (None for any other tactile device)."""
        return sensor.depth_model() if isinstance(sensor, SimTactile) else None

    def calibration(self) -> dict[str, Any]:
        """True lens, true hand-eye, board pose and gel circle of the sim world."""
        return self.world.calibration_truth()


class ReplayTruth:
    """Truth of a replayed ``nbs-edge sim capture`` file (absent for a recording without ``/gt`` topics)."""

    def __init__(self, cfg: NbsConfig, session: ReplaySession) -> None:
        self.cfg = cfg
        self.session = session
        self.camera_id = cfg.camera.id
        self.available = self._has_truth()

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any], camera: Any) -> ReplayTruth:
        return cls(cfg, ReplaySession.shared(context, replay_path(cfg.camera, "camera")))

    @property
    def reader(self) -> Any:
        return self.session.reader

    def _has_truth(self) -> bool:
        with self.session.lock:
            have = set(self.reader.topics())
        return VIEWS_TOPIC in have and topics.camera_topic(self.camera_id, "object_mask", GT) in have

    def _frame_truth(self, t_device_ns: int | None) -> ViewTruth:
        if t_device_ns is None:
            raise DataError("replay truth: the view carries no recorded log time (t_device_ns)")
        with self.session.lock:
            return view_truth_from_capture(self.reader, self.camera_id, None, "train", t_ns=t_device_ns)

    def _lookup(self, view: PriorView) -> ViewTruth:
        return self._frame_truth(view.t_device_ns)

    def prior_models(self) -> PriorModels | None:
        if not self.available:
            return None
        return sim_prior_models(SimMonoDepth(self.cfg.sim.mono), SimMaskGenerator(self.cfg.sim.masks), self._lookup)

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """The operator's click on the object, from its recorded true mask (None without truth)."""
        if not self.available:
            return None
        return prompt_on_mask(self._frame_truth(frame.provenance.t_device_ns).object_mask)

    def candidate_pool(self) -> np.ndarray:
        """Camera poses [M, 4, 4] of the recorded training frames: the only places a replay arm can go."""
        with self.session.lock:
            poses = [p.T for p in self.reader.camera_poses(self.camera_id)]
        return np.stack(poses) if poses else np.zeros((0, 4, 4))

    def heldout_views(self, n: int, seed: int = 0) -> list[HeldOutView]:
        if not self.available:
            return []
        from nbs_edge.recording import codec

        with self.session.lock:
            frames = list(self.reader.rgbd_frames(self.camera_id, GT_EVAL))
            topic = topics.camera_topic(self.camera_id, "object_mask", GT_EVAL)
            masks = {m.sequence: codec.decode_raw(m.data, topic)[0].astype(bool)
                     for m in self.reader.messages([topic])}
        out = []
        for f in frames[:n]:
            seq = f.provenance.seq
            out.append(HeldOutView(f.T_base_camera.copy(), f.intrinsics, f.color.astype(np.float32) / 255.0,
                                   f.depth.copy(), masks.get(seq, np.zeros(f.depth.shape, bool)), f"heldout-{seq}"))
        return out

    def touch_truth(self) -> TouchTruth | None:
        return None

    def tactile_depth(self, sensor: Any) -> None:
        """A replayed tactile stream is run through its configured depth model file."""
        return None

    def calibration(self) -> dict[str, Any] | None:
        return None
