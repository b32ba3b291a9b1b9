"""Fault injection: dropped frames, latency, disconnect after t, frozen arm feedback."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge.errors import (
    ConfigError,
    DataError,
    DeviceOperationError,
    DeviceTimeoutError,
    StaleReadingError,
)
from nbs_edge.sims.replay import McapReplayArm, McapReplayCamera
from nbs_edge.sims.replay_session import ReplayOptions
from tests.replay.replay_helpers import run


def _index(frame, capture):
    return [c.provenance.t_host_ns for c in capture.frames].index(frame.provenance.t_device_ns)


def test_drop_every_third_frame_fast(capture):
    async def scenario():
        async with McapReplayCamera.open(capture.path, as_fast_as_possible=True, drop_every_n=3) as cam:
            return [_index(await cam.read(timeout=1.0), capture) for _ in range(6)]

    # readings 3, 6, 9 ... (1-based) of the looping stream 0 1 2 3 4 5 0 1 2 are dropped
    assert run(scenario()) == [0, 1, 3, 4, 0, 1]


def test_drop_every_second_frame_paced(capture):
    async def scenario():
        async with McapReplayCamera.open(capture.path, speed=4.0, loop=False, drop_every_n=2) as cam:
            got = [_index(await cam.read(timeout=2.0), capture) for _ in range(3)]
            with pytest.raises(DeviceTimeoutError):
                await cam.read(timeout=0.3)
            return got

    assert run(scenario()) == [0, 2, 4]


def test_latency_delays_every_reading(capture):
    async def scenario():
        async with McapReplayCamera.open(capture.path, as_fast_as_possible=True, latency_s=0.15) as cam:
            t0 = time.monotonic()
            for _ in range(3):
                await cam.read(timeout=1.0)
            elapsed = time.monotonic() - t0
            with pytest.raises(DeviceTimeoutError):
                await cam.read(timeout=0.05)  # latency longer than the timeout
            return elapsed

    elapsed = run(scenario())
    assert 0.45 <= elapsed < 0.45 + 0.3


def test_latency_shifts_paced_arrivals(capture):
    async def scenario(latency):
        async with McapReplayCamera.open(capture.path, speed=1.0, latency_s=latency) as cam:
            t0 = time.monotonic()
            await cam.read(timeout=2.0)
            return time.monotonic() - t0

    assert run(scenario(0.0)) < 0.1
    assert 0.25 <= run(scenario(0.3)) < 0.45


def test_disconnect_after_t_fails_reads(capture):
    async def scenario():
        async with McapReplayCamera.open(capture.path, speed=1.0, disconnect_after_s=0.25) as cam:
            await cam.read(timeout=1.0)
            t0 = time.monotonic()
            with pytest.raises(DeviceOperationError, match="link lost"):
                for _ in range(20):
                    await cam.read(timeout=5.0)  # fails at the disconnect, not after 5 s
            assert time.monotonic() - t0 < 0.5
            with pytest.raises(DeviceOperationError, match="link lost"):
                cam.latest(max_age=10.0)
            assert cam.link_lost()
        assert not cam.connected

    run(scenario())


def test_disconnected_arm_refuses_moves(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, as_fast_as_possible=True, disconnect_after_s=0.1) as arm:
            target = capture.arm_states[2].T_base_tcp
            await arm.move_to_pose(target, timeout=1.0)
            await asyncio.sleep(0.15)
            with pytest.raises(DeviceOperationError, match="link lost"):
                await arm.move_to_pose(target, timeout=1.0)
            with pytest.raises(DeviceOperationError, match="link lost"):
                await arm.state()

    run(scenario())


def test_frozen_feedback_goes_stale_and_moves_are_not_confirmed(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, speed=1.0, freeze_feedback_after_s=0.05,
                                      move_speed_m_s=10.0) as arm:
            before = await arm.read(timeout=1.0)
            await asyncio.sleep(0.1)
            last = await arm.read(timeout=0.2)  # the last reading published before the freeze
            with pytest.raises(DeviceTimeoutError):
                await arm.read(timeout=0.2)  # no fresh feedback since
            assert last.provenance.t_host_ns - before.provenance.t_host_ns < 0.1e9
            with pytest.raises(StaleReadingError):
                arm.latest(max_age=0.05)
            assert (await arm.state()).provenance.seq == arm.latest(max_age=10.0).provenance.seq  # frozen
            t0 = time.monotonic()
            with pytest.raises(DeviceTimeoutError, match="feedback frozen"):
                await arm.move_to_pose(capture.arm_states[3].T_base_tcp, timeout=0.5)
            assert 0.45 < time.monotonic() - t0 < 1.0
            assert np.array_equal((await arm.state()).joint_positions, before.joint_positions)
            arm.freeze_feedback(False)
            with pytest.raises(DeviceTimeoutError):  # the option still holds it frozen
                await arm.read(timeout=0.1)

    run(scenario())


def test_runtime_freeze_and_unfreeze(capture):
    async def scenario():
        async with McapReplayArm.open(capture.path, as_fast_as_possible=True) as arm:
            await arm.read(timeout=1.0)
            arm.freeze_feedback(True)
            with pytest.raises(DeviceTimeoutError):
                await arm.read(timeout=0.1)
            arm.freeze_feedback(False)
            after = await arm.read(timeout=1.0)
            assert after.provenance.seq > 0

    run(scenario())


def test_bad_options_are_config_errors():
    with pytest.raises(ConfigError, match="camera.options.dorp_every_n: unknown key; did you mean 'drop_every_n'"):
        ReplayOptions.from_options({"dorp_every_n": 3}, "camera.options")
    with pytest.raises(ConfigError, match="camera.options.speed"):
        ReplayOptions.from_options({"speed": 0}, "camera.options")
    with pytest.raises(ConfigError, match="camera.options.drop_every_n: .*0 \\(off\\) or >= 2"):
        ReplayOptions.from_options({"drop_every_n": 1}, "camera.options")


def test_a_failing_recording_surfaces_in_read_instead_of_a_silent_stall(capture, monkeypatch):
    async def scenario():
        cam = McapReplayCamera.open(capture.path, speed=1.0)

        def broken(t_ns):
            raise DataError(f"{capture.path}: corrupt chunk at offset 1234")

        monkeypatch.setattr(cam, "_read_recorded", broken)
        async with cam:
            t0 = time.monotonic()
            with pytest.raises(DeviceOperationError, match="replay failed: .*offset 1234"):
                await cam.read(timeout=5.0)
            assert time.monotonic() - t0 < 4.0
            with pytest.raises(DeviceOperationError, match="replay failed"):
                await cam.read(timeout=5.0)

    run(scenario())


def test_a_garbled_recording_is_a_data_error_when_opening(capture, tmp_path):
    data = bytearray(capture.path.read_bytes())
    data[200:260] = b"\x00" * 60  # inside the first chunk
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(DataError, match="offset"):
        McapReplayCamera.open(tmp_path / "bad.mcap", as_fast_as_possible=True)
