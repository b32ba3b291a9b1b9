"""A recorded capture of posed views acting as a robot: nearest-pose moves and the frame at that pose."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.config import parse_config
from nbs_edge.errors import (
    ArmFaultError,
    ConfigError,
    DeviceOperationError,
    DeviceTimeoutError,
    MissingTopicsError,
)
from nbs_edge.geometry import axis_angle_to_matrix, compose, make_pose
from nbs_edge.sims.replay import McapReplayArm, McapReplayCamera
from tests.recording.session_builder import build_session
from tests.replay.replay_helpers import run


def _replay_cfg(path, **arm_options):
    return parse_config({
        "camera": {"type": "mcap_replay", "replay_file": str(path), "options": {"as_fast_as_possible": True}},
        "arm": {"type": "mcap_replay", "replay_file": str(path), "replay_pose_tolerance_m": 0.01,
                "options": {"as_fast_as_possible": True, **arm_options}},
        "tactile": {"type": "mcap_replay", "replay_file": str(path)},
    })


def test_camera_serves_the_frame_recorded_at_the_arm_pose(capture):
    async def scenario():
        ctx: dict = {}
        cfg = _replay_cfg(capture.path)
        cam, arm = registry.create("camera", cfg, ctx), registry.create("arm", cfg, ctx)
        assert isinstance(cam, McapReplayCamera) and isinstance(arm, McapReplayArm)
        assert len(ctx["mcap_replay"]) == 1  # the file is opened once per context
        served = []
        async with cam, arm:
            for i in (4, 1, 5, 1):
                nudge = make_pose(axis_angle_to_matrix([0.0, 0.02, 0.0]), [0.004, -0.003, 0.002])
                state = await arm.move_to_pose(compose(capture.arm_states[i].T_base_tcp, nudge), timeout=2.0)
                assert np.allclose(state.T_base_tcp, capture.arm_states[i].T_base_tcp, rtol=0, atol=1e-12)
                assert np.array_equal(state.joint_positions, capture.arm_states[i].joint_positions)
                f1, f2 = await cam.read(timeout=1.0), await cam.read(timeout=1.0)  # held until the next move
                served.append((f1, f2))
        return served

    for (f1, f2), i in zip(run(scenario()), (4, 1, 5, 1), strict=True):
        for f in (f1, f2):
            assert np.array_equal(f.color, capture.frames[i].color)
            assert np.array_equal(f.depth, capture.frames[i].depth)
            assert np.allclose(f.T_base_camera, capture.frames[i].T_base_camera, rtol=0, atol=1e-12)
        assert f2.provenance.seq > f1.provenance.seq


def test_move_outside_the_tolerance_is_a_clear_error(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, as_fast_as_possible=True, pose_tolerance_m=0.01) as arm:
            target = capture.arm_states[2].T_base_tcp.copy()
            target[0, 3] += 0.015
            with pytest.raises(DeviceOperationError, match=r"no recorded pose within 0.010 m .*nearest 0.015 m"):
                await arm.move_to_pose(target, timeout=1.0)
            target[0, 3] -= 0.008  # 7 mm away: fine
            state = await arm.move_to_pose(target, timeout=1.0)
            assert np.allclose(state.T_base_tcp, capture.arm_states[2].T_base_tcp, rtol=0, atol=1e-12)

    run(scenario())


def test_nearest_pose_prefers_the_matching_orientation(tmp_path):
    """Two recorded states at one position, different orientation: the one closer in rotation wins."""
    from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
    from nbs_edge.recording import SessionWriter

    R1, R2 = np.eye(3), axis_angle_to_matrix([0.0, 0.0, 1.0])
    with SessionWriter(tmp_path / "two.mcap") as w:
        for i, R in enumerate((R1, R2)):
            w.write_arm_state(ArmState(np.full(7, float(i)), make_pose(R, [0.5, 0.0, 0.3]), ArmMode.IDLE,
                                       Provenance("arm0", i, 100 + i)))
    arm = McapReplayArm.open(tmp_path / "two.mcap", as_fast_as_possible=True)
    assert arm.nearest_pose(make_pose(axis_angle_to_matrix([0, 0, 0.9]), [0.5, 0.0, 0.3]))[0] == 1
    assert arm.nearest_pose(make_pose(axis_angle_to_matrix([0, 0, 0.1]), [0.5, 0.0, 0.3]))[0] == 0


def test_move_joints_goes_to_the_nearest_recorded_configuration(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, as_fast_as_possible=True, joint_tolerance_rad=0.05) as arm:
            q = capture.arm_states[3].joint_positions + 0.01
            state = await arm.move_joints(q, timeout=1.0)
            assert np.array_equal(state.joint_positions, capture.arm_states[3].joint_positions)
            with pytest.raises(DeviceOperationError, match="no recorded joint configuration"):
                await arm.move_joints(q + 0.5, timeout=1.0)
            with pytest.raises(Exception, match="7 finite values"):
                await arm.move_joints(np.zeros(3), timeout=1.0)

    run(scenario())


def test_paced_move_takes_distance_over_speed_and_respects_the_timeout(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, speed=1.0, move_speed_m_s=2.0) as arm:
            start = (await arm.state()).T_base_tcp
            target = capture.arm_states[1].T_base_tcp
            expect = np.linalg.norm(target[:3, 3] - start[:3, 3]) / 2.0
            t0 = time.monotonic()
            await arm.move_to_pose(target, timeout=5.0)
            took = time.monotonic() - t0
            with pytest.raises(DeviceTimeoutError, match="move needs"):
                await arm.move_to_pose(capture.arm_states[4].T_base_tcp, timeout=0.05)
            return took, expect

    took, expect = run(scenario())
    assert expect > 0.1 and 0.8 * expect < took < expect + 0.15


def test_stop_and_emergency_stop_interrupt_a_move(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, speed=1.0, move_speed_m_s=0.5) as arm:
            move = asyncio.create_task(arm.move_to_pose(capture.arm_states[3].T_base_tcp, timeout=5.0))
            await asyncio.sleep(0.1)
            await arm.stop()
            with pytest.raises(DeviceOperationError, match="interrupted"):
                await move
            move = asyncio.create_task(arm.move_to_pose(capture.arm_states[3].T_base_tcp, timeout=5.0))
            await asyncio.sleep(0.1)
            await arm.emergency_stop()
            with pytest.raises(DeviceOperationError, match="interrupted"):
                await move
            assert (await arm.state()).in_fault
            with pytest.raises(ArmFaultError):
                await arm.move_to_pose(capture.arm_states[0].T_base_tcp, timeout=5.0)
            await arm.clear_faults()
            assert not (await arm.state()).in_fault

    run(scenario())


def test_missing_topics_fail_with_the_list(tmp_path):
    s = build_session(tmp_path / "camonly.mcap", n_views=2, arm=False, tactile=False)
    cfg = _replay_cfg(s.path)
    with pytest.raises(MissingTopicsError) as info:
        registry.create("arm", cfg, {})
    assert info.value.missing == ["/arm/arm0/joint_states"]
    with pytest.raises(MissingTopicsError, match="/tactile/tactile0/image"):
        registry.create("tactile", cfg, {})
    cfg2 = parse_config({"camera": {"type": "mcap_replay", "replay_file": str(s.path), "id": "cam7"}})
    with pytest.raises(MissingTopicsError) as info:
        registry.create("camera", cfg2, {})
    assert info.value.missing == ["/camera/cam7/calibration", "/camera/cam7/color", "/camera/cam7/depth"]
    cfg3 = parse_config({"camera": {"type": "mcap_replay", "replay_file": str(s.path), "id": "cam7",
                                    "options": {"source_id": "camera0"}}})
    assert registry.create("camera", cfg3, {}).device_id == "cam7"  # replays camera0 as cam7


def test_config_errors_name_the_field(tmp_path):
    with pytest.raises(ConfigError, match="camera.replay_file: required"):
        registry.create("camera", parse_config({"camera": {"type": "mcap_replay"}}), {})
    with pytest.raises(ConfigError, match="arm.replay_file: .*not found"):
        registry.create("arm", parse_config({"arm": {"type": "mcap_replay", "replay_file": str(tmp_path / "x")}}),
                        {})
