"""The robot cell as one typed object: the devices of a run and what its world knows.

``registry.build_rig(cfg)`` builds it; the supervisor and the CLI tools receive a Rig and never
look behind it. ``async with rig:`` connects the arm first, then the camera, the tactile sensor
and the safety box; leaving it stops and closes the arm first, then tries every other device and
re-raises the first failure afterwards.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

from nbs_edge.hal.base import close_all
from nbs_edge.hal.interfaces import Arm, RgbdCamera, SafetyIO, TactileSensor
from nbs_edge.hal.truth import GroundTruth, NoTruth


@dataclass(frozen=True, eq=False)
class Rig:
    camera: RgbdCamera
    arm: Arm
    tactile: TactileSensor | None = None
    safety: SafetyIO | None = None
    truth: GroundTruth = NoTruth()

    @property
    def devices(self) -> list[Any]:
        """Every device of the rig, arm first."""
        return [d for d in (self.arm, self.camera, self.tactile, self.safety) if d is not None]

    @property
    def estopped(self) -> bool:
        """The safety box reports an emergency stop."""
        return self.safety is not None and bool(self.safety.estopped)

    async def connect(self) -> None:
        """Connect every device, arm first; on a failure, close what was opened and re-raise."""
        try:
            for dev in self.devices:
                await dev.connect()
        except BaseException:
            with contextlib.suppress(Exception):  # the connect failure is the one to report
                await self.close()
            raise

    async def close(self) -> None:
        """Stop and close the arm first, then every other device; the first failure is re-raised."""
        await close_all(self.devices)

    async def __aenter__(self) -> Rig:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


__all__ = ["Rig"]
