"""``arm.type = "kortex_twin"``: the real Kortex client on an in-process, wire-exact Gen3 twin.

The twin (:class:`~nbs_edge.sims.kortex_server.KortexTwinServer` on its own loop thread) listens
on ``arm.host`` and ``options.twin_port`` (default ``arm.port``); the arm is the real
:class:`~nbs_edge.drivers.kinova.arm.KortexArm`, so every move goes over TCP/UDP as on a
controller. The twin's joint state drives the run's shared :class:`SimWorld`, so the sim camera
and tactile gel move with the arm. The twin checks a throwaway user and password made for this
run only (or the configured ones, when given); nothing is stored.
"""

from __future__ import annotations

import asyncio
import secrets
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig, validate_options
from nbs_edge.drivers.kinova.arm import KortexArm
from nbs_edge.errors import ConfigError, DeviceInitError
from nbs_edge.sims.kortex_server import KortexTwinThread
from nbs_edge.sims.kortex_twin_arm import TwinArm
from nbs_edge.sims.options import KortexTwinOptions
from nbs_edge.sims.sim_arm import HOME_Q, KIN_CONTEXT_KEY
from nbs_edge.sims.world import SimWorld


class KortexTwinArm(KortexArm):
    """KortexArm whose controller is a twin started on connect and stopped on close."""

    def __init__(self, cfg: NbsConfig, world: SimWorld, kinematics: Any, options: KortexTwinOptions) -> None:
        super().__init__(cfg.arm, kinematics, options)
        self.world = world
        self._twin_port = cfg.arm.port if options.twin_port is None else options.twin_port
        self.twin_arm = TwinArm(kinematics, q0_deg=np.rad2deg(_start_q(world, kinematics)))
        self._twin: KortexTwinThread | None = None
        self._pose_key: bytes | None = None
        self._pose: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg: NbsConfig, context: dict[str, Any]) -> KortexTwinArm:
        kin = context.get(KIN_CONTEXT_KEY)
        if kin is None:
            from nbs_edge.planning.kinematics import Gen3Kinematics

            kin = context[KIN_CONTEXT_KEY] = Gen3Kinematics.from_config(cfg)
        opts = validate_options(KortexTwinOptions, cfg.arm.options, "arm.options", "Kortex twin options")
        return cls(cfg, SimWorld.shared(cfg, context), kin, opts)

    @property
    def twin(self) -> KortexTwinThread | None:
        return self._twin

    def _twin_tcp_pose(self) -> np.ndarray:
        """FK [4, 4] of the twin's joints now (cached while the arm stands still)."""
        q = self.twin_arm.q()
        key = np.round(q, 9).tobytes()
        if key != self._pose_key or self._pose is None:
            self._pose, self._pose_key = self._kinematics().fk(q[None])[0], key
        return self._pose

    async def _endpoint(self) -> tuple[str, int, str, str]:
        try:
            user, password = self.cfg.credentials()
        except ConfigError:  # the twin is ours: a throwaway pair for this run only
            user, password = "nbs-" + secrets.token_hex(4), secrets.token_urlsafe(16)
        host = self.cfg.host
        self._twin = KortexTwinThread(host=host, port=self._twin_port, username=user, password=password,
                                      arm=self.twin_arm)
        try:
            server = await asyncio.to_thread(self._twin.start)
        except OSError as exc:
            self._twin = None
            raise DeviceInitError(f"arm '{self.device_id}': the Kortex twin cannot listen on {host}:{self._twin_port} "
                                  f"(TCP) and {self._twin_port + 1} (UDP): {exc.strerror or exc}; free the port or set "
                                  "arm.options.twin_port (0 = any free port)") from None
        self.world.follow(self._twin_tcp_pose)
        return host, server.port, user, password

    async def _close(self) -> None:
        try:
            await super()._close()
        finally:
            if self._twin is not None:
                self.world.follow(None)
                await asyncio.to_thread(self._twin.stop)
                self._twin = None


def _start_q(world: SimWorld, kin: Any) -> np.ndarray:
    """Joints [7] (rad) of the world's start TCP pose (IK seeded at Home), else Home."""
    res = kin.ik(world.T_base_tcp[None], q_seed=HOME_Q[None])
    return res.q[0].copy() if bool(res.feasible[0]) else HOME_Q.copy()
