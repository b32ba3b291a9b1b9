"""Replay pacing: recorded timestamps on the monotonic clock with a speed factor, or as fast as possible."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from nbs_edge.errors import DeviceTimeoutError
from nbs_edge.sims.replay import McapReplayArm, McapReplayCamera, McapReplayTactile
from tests.replay.replay_helpers import run


@pytest.mark.parametrize("speed", [1.0, 2.5])
def test_camera_paced_by_recorded_times_and_speed(capture, speed):
    async def scenario():
        cam = McapReplayCamera.open(capture.path, speed=speed, loop=False)
        async with cam:
            frames = [await cam.read(timeout=5.0) for _ in range(6)]
        return frames

    frames = run(scenario())
    host = np.array([f.provenance.t_host_ns for f in frames], dtype=np.float64) * 1e-9
    rec = np.array([f.provenance.t_device_ns for f in frames], dtype=np.float64) * 1e-9
    assert np.array_equal(rec, [f.provenance.t_host_ns * 1e-9 for f in capture.frames])  # all, in order
    gaps = np.diff(host)
    want = 0.1 / speed
    assert 0.8 * want < np.median(gaps) < 1.25 * want  # loose: the CI machine is shared
    assert abs((host[-1] - host[0]) - 5 * want) < 0.3 * 5 * want + 0.03
    for f, want_f in zip(frames, capture.frames, strict=True):
        assert np.array_equal(f.color, want_f.color) and np.allclose(f.T_base_camera, want_f.T_base_camera, rtol=0, atol=1e-12)


def test_as_fast_as_possible_delivers_every_frame_in_order_then_loops(capture):
    async def scenario():
        cam = McapReplayCamera.open(capture.path, as_fast_as_possible=True)
        async with cam:
            t0 = time.monotonic()
            frames = [await cam.read(timeout=1.0) for _ in range(8)]
            return frames, time.monotonic() - t0

    frames, elapsed = run(scenario())
    assert elapsed < 0.3 * 0.7 * 6  # recorded span is 0.5 s; no pacing
    idx = [int(np.argmin([abs(f.provenance.t_device_ns - c.provenance.t_host_ns) for c in capture.frames]))
           for f in frames]
    assert idx == [0, 1, 2, 3, 4, 5, 0, 1]
    assert [f.provenance.seq for f in frames] == list(range(1, 9))
    assert all(np.array_equal(f.color, capture.frames[i].color) for f, i in zip(frames, idx, strict=True))


def test_end_of_recording_without_loop_times_out(capture):
    async def scenario():
        cam = McapReplayCamera.open(capture.path, as_fast_as_possible=True, loop=False)
        async with cam:
            for _ in range(6):
                await cam.read(timeout=1.0)
            with pytest.raises(DeviceTimeoutError, match="end of recording"):
                await cam.read(timeout=1.0)

    run(scenario())


def test_tactile_replay_round_trips_frames(capture):
    async def scenario():
        sensor = McapReplayTactile.open(capture.path, as_fast_as_possible=True)
        async with sensor:
            return [await sensor.read(timeout=1.0) for _ in range(6)]

    got = run(scenario())
    for f, want in zip(got, capture.tactile, strict=True):
        assert np.array_equal(f.image, want.image) and f.calibration_id == "dt-calib-7"
        assert f.provenance.device_id == "tactile0" and f.camera == want.camera


def test_paced_arm_follows_the_recording_until_commanded(capture):
    async def scenario():
        arm = McapReplayArm.open(capture.path, speed=1.0, loop=False)
        async with arm:
            first = await arm.read(timeout=1.0)
            await asyncio.sleep(0.33)
            later = await arm.read(timeout=1.0)
        return first, later

    first, later = run(scenario())
    assert np.array_equal(first.joint_positions, capture.arm_states[0].joint_positions)
    # 0.33 s into a recording with states every 0.1 s: state 3 (4 on a slow machine)
    i = [np.array_equal(later.joint_positions, s.joint_positions) for s in capture.arm_states].index(True)
    assert i in (3, 4)
