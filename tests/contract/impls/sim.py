"""Sim twins (SimCamera, SimArm, SimTactile) in the HAL contract suites."""

from __future__ import annotations

from functools import cache
from typing import Any

from nbs_edge.config import NbsConfig
from nbs_edge.sims.devices import SimArm, SimCamera, SimTactile
from nbs_edge.sims.sim_arm import KIN_CONTEXT_KEY


@cache
def _kinematics() -> Any:
    from nbs_edge.planning.kinematics import Gen3Kinematics

    return Gen3Kinematics()


def _cfg(realtime: bool) -> NbsConfig:
    cfg = NbsConfig()
    cfg.sim.realtime_moves = realtime
    cfg.sim.move_speed_scale = 5.0
    return cfg


def _context() -> dict[str, Any]:
    return {KIN_CONTEXT_KEY: _kinematics()}


CAMERAS = [("sim", lambda: SimCamera.from_config(_cfg(False), _context()))]
TACTILES = [("sim", lambda: SimTactile.from_config(_cfg(False), _context()))]
ARMS = [
    ("sim_instant", lambda: SimArm.from_config(_cfg(False), _context())),
    ("sim_realtime", lambda: SimArm.from_config(_cfg(True), _context())),
]
COVERS = {"camera": {"sim"}, "tactile": {"sim"}, "arm": {"sim"}}  # the registry backends (kind -> types) these entries implement
