"""KortexArm (the real Kortex client) against the wire-exact twin started in the scenario's own loop."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator

from nbs_edge.config import ArmConfig
from nbs_edge.drivers.kinova.arm import KortexArm
from nbs_edge.sims.kortex_server import KortexTwinServer
from nbs_edge.sims.kortex_twin_arm import TwinArm, shared_kinematics

_USER, _PASSWORD = "contract-user", "contract-secret"  # the twin's own throwaway credentials


@contextlib.asynccontextmanager
async def _kortex_arm_with_twin() -> AsyncIterator[KortexArm]:
    kin = shared_kinematics()
    async with KortexTwinServer(port=0, username=_USER, password=_PASSWORD, arm=TwinArm(kin)) as twin:
        cfg = ArmConfig(type="kortex", id="kortex0", host="127.0.0.1", port=twin.port, username=_USER,
                        password=_PASSWORD, cyclic_rate_hz=200.0)
        arm = KortexArm(cfg, kin)
        try:
            yield arm
        finally:
            await arm.close()


ARMS = [("kortex_twin", _kortex_arm_with_twin)]
