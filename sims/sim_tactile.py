"""SimTactile: a DenseTact-like twin on the arm (gel pose T_base_tcp @ sim.tactile.T_tcp_sensor).

Streams :class:`TactileFrame` images at ``sim.tactile.fps``; the matching radial depth, contact
mask and contact points (ground truth for the touch issue) come from :meth:`SimTactile.ground_truth`.
"""

from __future__ import annotations

from typing import Any

from nbs_edge.config import NbsConfig
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.sims.sensors import TactileReading
from nbs_edge.sims.sim_stream import SimStreamDevice
from nbs_edge.sims.world import SimWorld

CALIBRATION_ID = "sim-densetact"
GT_HISTORY = 32


class SimTactile(SimStreamDevice[TactileFrame, TactileReading]):
    """``ground_truth(seq)``: radial gel depth [H, W] (m), contact mask and contact points of frame ``seq``."""

    kind = "tactile"
    history = GT_HISTORY

    def __init__(self, world: SimWorld, device_id: str = "tactile0", fps: float = 30.0) -> None:
        super().__init__(device_id, fps)
        self.world = world

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimTactile:
        return cls(SimWorld.shared(cfg, context), cfg.tactile.id, cfg.sim.tactile.fps)

    @property
    def camera(self) -> FisheyeCamera:
        return self.world.tactile.camera

    def _produce(self, seq: int) -> tuple[TactileFrame, TactileReading]:
        reading = self.world.touch()
        frame = TactileFrame(reading.image, CALIBRATION_ID, Provenance.now(self.device_id, seq),
                             reading.camera, reading.T_base_sensor.copy())
        return frame, reading
