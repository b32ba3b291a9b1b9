"""SimCamera: a live-rendering RGB-D twin at the arm's current camera pose.

While connected it streams at ``camera.fps``: each frame is rendered at the true camera pose
(T_base_tcp @ hand_eye.T_tcp_camera; the exact render is reused while the arm stands still),
passed through the RGB-D sensor model, and published with the *reported* (noisy) pose.
Ground truth for frame ``seq`` (exact colour/depth/instances/object mask and the true pose):
:meth:`SimCamera.ground_truth` (the last ``GT_HISTORY`` frames are kept).

Fault injection (``camera.options``, :class:`~nbs_edge.sims.options.SimCameraOptions`): a reported
pose offset, a camera that lies about where it is (the supervisor's pose check must catch it).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from nbs_edge.config import NbsConfig
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.sims.options import SimCameraOptions
from nbs_edge.sims.sim_stream import SimStreamDevice
from nbs_edge.sims.world import SimView, SimWorld

GT_HISTORY = 64  # ~2 s at 30 fps; frames share one exact render while the arm stands still


class SimCamera(SimStreamDevice[RgbdFrame, SimView]):
    """``ground_truth(seq)`` is the :class:`SimView` (frame + exact render + true pose + prior truth)."""

    kind = "camera"
    history = GT_HISTORY
    no_truth_message = "no frame rendered yet"

    def __init__(self, world: SimWorld, device_id: str = "camera0", fps: float = 30.0,
                 options: SimCameraOptions | None = None) -> None:
        super().__init__(device_id, fps)
        self.world = world
        self.options = options or SimCameraOptions()
        self._pose_offset = _offset_transform(self.options)

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimCamera:
        opts = SimCameraOptions.model_validate(cfg.camera.options)
        return cls(SimWorld.shared(cfg, context), cfg.camera.id, cfg.camera.fps, opts)

    @property
    def intrinsics(self) -> PinholeCamera:
        return self.world.camera

    def _produce(self, seq: int) -> tuple[RgbdFrame, SimView]:
        view = self.world.camera_view(seq, None, self.device_id)
        if self._pose_offset is not None and view.frame.T_base_camera is not None:
            T = view.frame.T_base_camera.copy()
            T[:3, :3] = self._pose_offset[:3, :3] @ T[:3, :3]
            T[:3, 3] += self._pose_offset[:3, 3]
            view = dataclasses.replace(view, frame=dataclasses.replace(view.frame, T_base_camera=T))
        return view.frame, view


def _offset_transform(opts: SimCameraOptions) -> np.ndarray | None:
    """The injected pose error [4, 4] (rotation about the base axes, base-frame translation), None when zero."""
    if not any(opts.pose_offset_m) and not any(opts.pose_offset_deg):
        return None
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", opts.pose_offset_deg, degrees=True).as_matrix()
    T[:3, 3] = opts.pose_offset_m
    return T
