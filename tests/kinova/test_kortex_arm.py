"""KortexArm (HAL Arm) end to end: registry, in-process twin thread, cyclic state, moves, faults, lost link."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.config import ArmConfig, load_config, parse_config
from nbs_edge.drivers.kinova.arm import KortexArm
from nbs_edge.errors import ArmFaultError, DeviceOperationError
from nbs_edge.hal import Arm, ArmMode
from nbs_edge.sims.kortex_server import KortexTwinServer, TwinFaults
from nbs_edge.sims.kortex_twin_arm import HOME_DEG, TwinArm
from nbs_edge.sims.kortex_twin_backend import KortexTwinArm
from tests.kinova.conftest import PASSWORD, USER, run

HOME = np.radians(HOME_DEG)


def test_registry_builds_the_twin_backend_from_the_example_config_and_it_moves_the_world(kin, monkeypatch):
    monkeypatch.delenv("NBS_KORTEX_USERNAME", raising=False)
    monkeypatch.delenv("NBS_KORTEX_PASSWORD", raising=False)
    cfg = load_config("examples/sim-kortex.toml")
    cfg.arm.options["twin_port"] = 0  # ephemeral for the test
    cls = registry.load_class(registry.find_backend("arm", "kortex_twin"))
    assert issubclass(cls, KortexArm)  # the real client, on a twin
    context = {"gen3_kinematics": kin}
    arm = cls.from_config(cfg, context)
    world = context["sim_world"]

    async def scenario():
        async with arm:
            assert isinstance(arm, Arm) and arm.dof == 7
            s = await arm.read(2.0)
            assert np.allclose(s.T_base_tcp, world.T_base_tcp, atol=1e-5)  # the world follows the twin's joints
            start = world.T_base_camera.copy()
            target = s.joint_positions + np.array([0.1, -0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
            after = await arm.move_joints(target, timeout=10.0)
            assert np.allclose(np.cos(after.joint_positions - target), 1.0, atol=1e-6)
            assert after.mode == ArmMode.IDLE
            assert np.allclose(world.T_base_tcp, kin.fk(target)[0], atol=1e-5)
            assert np.allclose(world.T_base_camera, after.T_base_tcp @ np.asarray(cfg.hand_eye.T_tcp_camera),
                               atol=1e-4)
            assert np.linalg.norm(world.T_base_camera[:3, 3] - start[:3, 3]) > 0.02  # the camera moved with it
            T = after.T_base_tcp.copy()
            T[2, 3] -= 0.03
            after = await arm.move_to_pose(T, timeout=10.0)
            assert np.linalg.norm(after.T_base_tcp[:3, 3] - T[:3, 3]) < 2e-3
            assert arm.latest(0.5).provenance.seq > s.provenance.seq
            await arm.connect()  # idempotent
        await arm.close()

    run(scenario())


def _cfg(port: int) -> ArmConfig:
    return ArmConfig(type="kortex", id="gen3", host="127.0.0.1", port=port, username=USER, password=PASSWORD,
                     cyclic_rate_hz=100.0)


def test_fault_during_move_surfaces_as_arm_fault(kin):
    async def scenario():
        faults = TwinFaults(arm_fault_after_s=0.1)
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin), faults=faults) as tw:
            arm = KortexArm(_cfg(tw.port), kin)
            async with arm:
                with pytest.raises(ArmFaultError):
                    await arm.move_joints(HOME + 0.3, timeout=5.0)
                assert (await arm.state()).mode == ArmMode.FAULT
                n_exec = sum(n == "ExecuteAction" for _, n in tw.received)
                with pytest.raises(ArmFaultError):  # refused locally while faulted
                    await arm.move_joints(HOME, timeout=5.0)
                assert sum(n == "ExecuteAction" for _, n in tw.received) == n_exec
                faults.arm_fault_after_s = None
                await arm.clear_faults()
                await arm.move_joints(HOME, timeout=5.0)

    run(scenario())


def test_lost_connection_mid_move_reports_disconnected(kin):
    async def scenario():
        faults = TwinFaults(drop_connection_after_s=0.2)
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin), faults=faults) as tw:
            arm = KortexArm(_cfg(tw.port), kin)
            await arm.connect()
            with pytest.raises(DeviceOperationError, match="connection lost"):
                await asyncio.wait_for(arm.move_joints(HOME + 0.6, timeout=4.0), 4.0)
            assert not tw.arm.moving
            with pytest.raises(DeviceOperationError, match="lost"):
                await arm.state()
            await arm.close()
            await arm.close()

    run(scenario())


@pytest.mark.parametrize("io_thread", [True, False])
def test_blocked_application_loop_does_not_silence_the_session(kin, io_thread):
    """CPU work blocking the app's loop mid-move: with the I/O thread keep-alive goes on and the move
    ends; without it the controller (twin in its own thread) hears nothing and stops the move."""
    cfg = parse_config({"arm": {"type": "kortex_twin", "id": "gen3", "username": USER, "password": PASSWORD,
                                "options": {"twin_port": 0, "connection_inactivity_ms": 600, "io_thread": io_thread}}})
    arm = KortexTwinArm.from_config(cfg, {"gen3_kinematics": kin})

    async def scenario():
        async with arm:
            s = await arm.read(2.0)
            target = s.joint_positions.copy()
            target[0] += 0.8  # 1 s at the default 0.8 rad/s
            move = asyncio.ensure_future(arm.move_joints(target, timeout=10.0))
            await asyncio.sleep(0.2)
            import time

            time.sleep(1.2)  # the application's loop is blocked (e.g. a training step)
            if io_thread:
                after = await move
                assert np.isclose(np.cos(after.joint_positions[0] - target[0]), 1.0)
            else:
                with pytest.raises(DeviceOperationError, match="aborted"):
                    await move

    run(scenario())
