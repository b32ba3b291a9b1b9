"""SimTactile: a DenseTact-like twin on the arm (gel pose T_base_tcp @ sim.tactile.T_tcp_sensor).

Streams :class:`TactileFrame` images at ``sim.tactile.fps``, each sensed against the scene at the
arm's pose when it is produced, so a moving SimArm presses the gel in and out of contact. The
matching radial depth, contact mask and contact points (ground truth) come from
:meth:`SimTactile.ground_truth`; :meth:`SimTactile.depth_model` is the simulated DenseTact
network for the touch pipeline (:class:`SimTactileDepth`: the true radial depth with noise,
blur and a gel-edge bias). Fault injection: :meth:`SimTactile.go_silent` stops the stream.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter

from nbs_edge.config import NbsConfig, SimTactileConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.sims.sensors import TactileReading
from nbs_edge.sims.sim_stream import SimStreamDevice
from nbs_edge.sims.world import SimWorld

CALIBRATION_ID = "sim-densetact"
GT_HISTORY = 32
_DEPTH_STREAM = 0x7AC7


class SimTactile(SimStreamDevice[TactileFrame, TactileReading]):
    """``ground_truth(seq)``: radial gel depth [H, W] (m), contact mask and contact points of frame ``seq``."""

    kind = "tactile"
    history = GT_HISTORY

    def __init__(self, world: SimWorld, device_id: str = "tactile0", fps: float = 30.0) -> None:
        super().__init__(device_id, fps)
        self.world = world
        self._silent_from: float | None = None  # monotonic time from which no frame is produced
        self._wake = threading.Event()
        self.last_frame_t: float | None = None  # monotonic time of the last frame produced

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimTactile:
        return cls(SimWorld.shared(cfg, context), cfg.tactile.id, cfg.sim.tactile.fps)

    @property
    def camera(self) -> FisheyeCamera:
        return self.world.tactile.camera

    def go_silent(self, after_s: float = 0.0) -> None:
        """Fault injection: no frame is produced from ``after_s`` seconds on (until :meth:`resume`)."""
        self._wake.clear()
        self._silent_from = time.monotonic() + max(0.0, after_s)

    def resume(self) -> None:
        self._silent_from = None
        self._wake.set()

    def _silent(self) -> bool:
        return self._silent_from is not None and time.monotonic() >= self._silent_from

    async def _close(self) -> None:
        self._wake.set()  # a worker held by go_silent() returns
        await super()._close()

    def _produce(self, seq: int) -> tuple[TactileFrame, TactileReading]:
        while self._silent() and not self._wake.wait(0.05):
            pass
        prov = Provenance.now(self.device_id, seq)  # the exposure: the gel pose is read now, then rendered
        reading = self.world.touch()
        frame = TactileFrame(reading.image, CALIBRATION_ID, prov, reading.camera, reading.T_base_sensor.copy())
        self.last_frame_t = time.monotonic()
        return frame, reading

    def depth_model(self) -> SimTactileDepth:
        """The simulated DenseTact depth network of this twin (``nbs_edge.touch.TactileDepth``)."""
        return SimTactileDepth(self, self.world.cfg.sim.tactile, self.world.scene.seed)


class SimTactileDepth:
    """What a DenseTact network would predict for a SimTactile frame: the true radial depth, blurred
    (Gaussian, ``depth_blur_px``, normalised inside the gel), biased by ``depth_edge_bias_m`` *
    (theta / 90 deg)^2 towards the rim and with N(0, ``depth_noise_m``) noise drawn from
    (scene seed, frame seq). Works on frames whose ground truth the twin still holds."""

    needs_reference = False

    def __init__(self, device: SimTactile, cfg: SimTactileConfig, seed: int = 0) -> None:
        self.device = device
        self.cfg = cfg
        self.seed = seed
        rays = device.camera.rays()
        theta = np.arccos(np.clip(rays[..., 2], -1.0, 1.0))
        self._edge = (theta / (np.pi / 2)) ** 2  # [H, W]

    def predict(self, frame: TactileFrame, reference: TactileFrame | None = None) -> np.ndarray:
        if frame.provenance.device_id != self.device.device_id:
            raise DataError(f"tactile '{self.device.device_id}': simulated depth asked for a frame of "
                            f"'{frame.provenance.device_id}'")
        truth = self.device.ground_truth(frame.provenance.seq).radial_depth.astype(np.float64)
        on_gel = truth > 0
        depth = truth
        if self.cfg.depth_blur_px > 0:
            weight = gaussian_filter(on_gel.astype(np.float64), self.cfg.depth_blur_px, mode="constant")
            depth = gaussian_filter(truth, self.cfg.depth_blur_px, mode="constant") / np.maximum(weight, 1e-9)
        rng = np.random.default_rng([self.seed, _DEPTH_STREAM, int(frame.provenance.seq)])
        depth = depth + self.cfg.depth_edge_bias_m * self._edge + rng.normal(0.0, self.cfg.depth_noise_m, depth.shape)
        return np.where(on_gel, np.maximum(depth, 0.0), 0.0).astype(np.float32)
