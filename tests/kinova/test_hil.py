"""Hardware in the loop (opt-in): ``pytest --hil=kinova:HOST`` with NBS_KORTEX_USERNAME/PASSWORD set.

Read-only checks plus the pin of the unconfirmed points (tool frame == end_effector_link, extrinsic
XYZ Euler angles): our FK against ComputeForwardKinematics and the measured pose. Nothing moves.
"""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import ArmConfig
from nbs_edge.drivers.kinova.client import KortexClient
from tests.kinova.conftest import run


@pytest.mark.hil("kinova")
def test_real_arm_readback_and_euler_convention(hil_target, kin):
    user, password = ArmConfig().credentials()

    async def scenario():
        client = KortexClient(hil_target, 10000)
        await client.connect(user, password)
        try:
            q = await client.get_measured_joint_angles()
            T_meas = await client.get_measured_pose()
            T_ctrl = await client.compute_fk(q)
            T_ours = kin.fk(q)[0]
            assert np.allclose(T_ctrl, T_meas, atol=5e-3)
            assert np.allclose(T_ours[:3, 3], T_ctrl[:3, 3], atol=5e-3)
            assert np.allclose(T_ours[:3, :3], T_ctrl[:3, :3], atol=1e-2)
        finally:
            await client.close()

    run(scenario())
