"""What the runtime needs from a twin beyond the HAL: prior-simulator truth and held-out views.

The supervisor reaches this module only through ``nbs_edge.registry.runtime_support``. Two
flavours, one interface:

- :class:`SimSupport` (``camera.type = "sim"``): truth of each captured frame from the live
  SimCamera (its ``ground_truth(seq)``), held-out views rendered exactly at poses sampled on the
  paper's sphere with a fixed seed (the same sampler and seed as ``nbs-edge sim capture``).
- :class:`ReplaySupport` (``camera.type = "mcap_replay"``): truth from the capture's ``/gt``
  topics, held-out views from its ``/gt/eval`` split.

Held-out views are never trained on; they exist only in twins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.recording import topics
from nbs_edge.sims.capture import GT_EVAL, view_truth_from_capture
from nbs_edge.sims.view_truth import ViewTruth
from nbs_edge.sims.world import SimWorld


@dataclass(frozen=True, eq=False)
class HeldOutView:
    """One evaluation view: exact colour [H, W, 3] float [0, 1], depth [H, W] (0 = none), object mask [H, W] bool."""

    T_world_camera: np.ndarray
    camera: PinholeCamera
    color: np.ndarray
    depth: np.ndarray
    object_mask: np.ndarray
    name: str


def prompt_on_mask(mask: np.ndarray) -> tuple[float, float] | None:
    """A pixel centre (u, v) on the mask nearest its centre of mass (None for an empty mask)."""
    if not mask.any():
        return None
    v, u = np.nonzero(mask)
    i = int(np.argmin((u - u.mean()) ** 2 + (v - v.mean()) ** 2))
    return float(u[i]) + 0.5, float(v[i]) + 0.5


class SimSupport:
    """Support for the live sim twins; ``attach(camera=...)`` after the devices exist."""

    def __init__(self, cfg: NbsConfig, world: SimWorld) -> None:
        self.cfg = cfg
        self.world = world
        self.camera: Any = None

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimSupport:
        return cls(cfg, SimWorld.shared(cfg, context))

    def attach(self, camera: Any) -> None:
        self.camera = camera

    def candidate_pool(self) -> np.ndarray | None:
        """Live sims sample candidates freely (None)."""
        return None

    def prior_plugins(self) -> tuple[Any, Any, Any]:
        """(mono depth, automatic masks, object masker) simulators; they take ``(rgb, truth)``."""
        return self.world.mono, self.world.masks, self.world.masks

    def truth_for(self, frame: RgbdFrame) -> ViewTruth:
        if self.camera is None or not hasattr(self.camera, "ground_truth"):
            raise DataError("sim support: no sim camera attached")
        return self.camera.ground_truth(frame.provenance.seq).view

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """The operator's click on the object, from its true mask."""
        return prompt_on_mask(self.truth_for(frame).object_mask)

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


class ReplaySupport:
    """Support for replay twins over a ``nbs-edge sim capture`` file."""

    def __init__(self, cfg: NbsConfig, reader: Any) -> None:
        self.cfg = cfg
        self.reader = reader
        self.camera_id = cfg.camera.id

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> ReplaySupport:
        from nbs_edge.sims.replay_base import replay_path
        from nbs_edge.sims.replay_session import ReplaySession

        return cls(cfg, ReplaySession.shared(context, replay_path(cfg.camera, "camera")).reader)

    def attach(self, camera: Any) -> None:  # the recording already holds the truth
        pass

    def candidate_pool(self) -> np.ndarray:
        """Camera poses [M, 4, 4] of the recorded training frames: the only places a replay arm can go."""
        poses = [p.T for p in self.reader.poses(child=topics.frame_id(self.camera_id))]
        return np.stack(poses) if poses else np.zeros((0, 4, 4))

    def prior_plugins(self) -> tuple[Any, Any, Any]:
        world_cfg = self.cfg
        from nbs_edge.sims.sensor_masks import SimMaskGenerator
        from nbs_edge.sims.sensor_mono import SimMonoDepth

        masks = SimMaskGenerator(world_cfg.sim.masks)
        return SimMonoDepth(world_cfg.sim.mono), masks, masks

    def truth_for(self, frame: RgbdFrame) -> ViewTruth:
        # replay twins renumber frames; the recorded log time (t_device_ns of a replayed frame) names the view
        return view_truth_from_capture(self.reader, self.camera_id, None, "train", t_ns=frame.provenance.t_device_ns)

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None:
        """The operator's click on the object, from its true mask."""
        return prompt_on_mask(self.truth_for(frame).object_mask)

    def heldout_views(self, n: int, seed: int = 0) -> list[HeldOutView]:
        frames = list(self.reader.rgbd_frames(self.camera_id, GT_EVAL))
        masks: dict[int, np.ndarray] = {}
        from nbs_edge.recording import codec

        topic = topics.camera_topic(self.camera_id, "object_mask", GT_EVAL)
        for m in self.reader.messages([topic]):
            masks[m.sequence] = codec.decode_raw(m.data, topic)[0].astype(bool)
        out = []
        for f in frames[:n]:
            seq = f.provenance.seq
            out.append(HeldOutView(f.T_base_camera.copy(), f.intrinsics, f.color.astype(np.float32) / 255.0,
                                   f.depth.copy(), masks.get(seq, np.zeros(f.depth.shape, bool)), f"heldout-{seq}"))
        return out
