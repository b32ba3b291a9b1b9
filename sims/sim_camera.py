"""SimCamera: a live-rendering RGB-D twin at the arm's current camera pose.

While connected it streams at ``camera.fps``: each frame is rendered at the true camera pose
(T_base_tcp @ the true hand-eye transform; the exact render is reused while the arm stands still),
passed through the RGB-D sensor model, and published with the *reported* (noisy) pose.
Ground truth for frame ``seq`` (exact colour/depth/instances/object mask and the true pose):
:meth:`SimCamera.ground_truth` (the last ``GT_HISTORY`` frames are kept).

Like the real drivers, the twin reports the intrinsics of ``camera.intrinsics_file`` when the
config names one (refused when written for another serial; the twin's serial is ``camera.serial``
or ``sim-<id>``), else its true lens (its "factory calibration").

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

    def __init__(self, world: SimWorld, device_id: str = "camera0", fps: float = 30.0, serial: str | None = None,
                 intrinsics_file: str | None = None, options: SimCameraOptions | None = None) -> None:
        super().__init__(device_id, fps)
        self.world = world
        self.serial = serial or f"sim-{device_id}"
        self.options = options or SimCameraOptions()
        self._pose_offset = _offset_transform(self.options)
        self._reported: PinholeCamera | None = None
        if intrinsics_file:
            from nbs_edge.calibration.files import intrinsics_for_camera

            cam = world.camera
            self._reported = intrinsics_for_camera(intrinsics_file, self.serial, cam.width, cam.height,
                                                   f"sim camera '{device_id}'")

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimCamera:
        return cls(SimWorld.shared(cfg, context), cfg.camera.id, cfg.camera.fps, cfg.camera.serial,
                   cfg.camera.intrinsics_file, SimCameraOptions.model_validate(cfg.camera.options))

    @property
    def intrinsics(self) -> PinholeCamera:
        return self._reported or self.world.camera

    def _produce(self, seq: int) -> tuple[RgbdFrame, SimView]:
        view = self.world.camera_view(seq, None, self.device_id)
        frame = view.frame
        if self._pose_offset is not None and frame.T_base_camera is not None:
            T = frame.T_base_camera.copy()
            T[:3, :3] = self._pose_offset[:3, :3] @ T[:3, :3]
            T[:3, 3] += self._pose_offset[:3, 3]
            frame = dataclasses.replace(frame, T_base_camera=T)
        if self._reported is not None:
            frame = dataclasses.replace(frame, intrinsics=self._reported)
        if frame is not view.frame:
            view = dataclasses.replace(view, frame=frame)
        return frame, view


def _offset_transform(opts: SimCameraOptions) -> np.ndarray | None:
    """The injected pose error [4, 4] (rotation about the base axes, base-frame translation), None when zero."""
    if not any(opts.pose_offset_m) and not any(opts.pose_offset_deg):
        return None
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", opts.pose_offset_deg, degrees=True).as_matrix()
    T[:3, 3] = opts.pose_offset_m
    return T
