"""``<section>.options`` of the sim backends (validated when the config is loaded)."""

from __future__ import annotations

from pydantic import Field

from nbs_edge.config import Section
from nbs_edge.drivers.kinova.options import KortexOptions


class SimCameraOptions(Section):
    """Fault injection of the sim camera: a camera that lies about its pose."""

    pose_offset_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="added to the reported camera position (base frame, m)")
    pose_offset_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="extra rotation of the reported camera pose (extrinsic xyz, degrees)")


class KortexTwinOptions(KortexOptions):
    """The Kortex client's options, plus where its in-process twin listens."""

    twin_port: int | None = Field(None, ge=0, lt=65535, description="TCP port of the twin (UDP is port + 1); "
                                  "None: arm.port, 0: any free port")
