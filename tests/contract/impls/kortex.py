"""KortexArm (the real Kortex client) against the wire-exact twin: a server started in the scenario's own
loop (backend ``kortex``), and the ``kortex_twin`` backend that starts its twin in a thread and moves the sim world."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from typing import Any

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


def _kortex_twin_backend() -> Any:
    from nbs_edge.config import parse_config
    from nbs_edge.sims.kortex_twin_backend import KortexTwinArm

    cfg = parse_config({"arm": {"type": "kortex_twin", "id": "kortex-twin", "cyclic_rate_hz": 200.0,
                                "options": {"twin_port": 0}}})
    return KortexTwinArm.from_config(cfg, {"gen3_kinematics": shared_kinematics()})


ARMS = [("kortex_client_on_twin_server", _kortex_arm_with_twin), ("kortex_twin_backend", _kortex_twin_backend)]
COVERS = {"arm": {"kortex", "kortex_twin"}}
