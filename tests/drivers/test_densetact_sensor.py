"""DenseTactSensor through the same capture path, fed by an MJPG AVI / image sequence stand-in."""

from __future__ import annotations

import asyncio

import cv2
import numpy as np
import pytest
from driver_test_utils import (
    densetact_calibration_dict,
    gel_frame,
    run,
    wait_until,
    write_json,
    write_mjpg_avi,
)

from nbs_edge import registry
from nbs_edge.config import parse_config
from nbs_edge.drivers.densetact import DenseTactCalibration, DenseTactSensor
from nbs_edge.drivers.video_source import classify_path
from nbs_edge.hal import TactileFrame, TactileSensor
from nbs_edge.hal.errors import ConfigError, DataError, DeviceUnavailableError, NotConnectedError


@pytest.fixture
def calibration() -> DenseTactCalibration:
    return DenseTactCalibration.from_dict(densetact_calibration_dict())


@pytest.fixture
def avi(tmp_path):
    return write_mjpg_avi(tmp_path / "gel.avi", 12)


def test_frames_from_an_mjpg_file(avi, calibration):
    async def scenario():
        sensor = DenseTactSensor("dt0", str(avi), calibration, fps=60.0)
        assert isinstance(sensor, TactileSensor) and sensor.source.kind == "file"
        with pytest.raises(NotConnectedError):
            await sensor.read(1.0)
        async with sensor:
            frames = [await sensor.read(timeout=2.0) for _ in range(4)]
        return frames

    frames = run(scenario())
    mask = calibration.mask()
    seqs = [f.provenance.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == 4
    for f in frames:
        assert isinstance(f, TactileFrame)
        assert f.image.shape == (640, 640, 3) and f.calibration_id == "dt-test-0001"
        assert f.camera == calibration.cropped_camera()
        assert not f.image[~mask].any()
        # content inside the gel = the synthetic frame's crop (RGB), within JPEG error
        idx = f.provenance.seq - 1
        want = gel_frame(idx % 12)[60:700, 200:840, ::-1].astype(int)
        err = np.abs(f.image.astype(int) - want)[mask]
        assert np.median(err) <= 3, np.median(err)


def test_file_source_is_paced_at_fps(avi, calibration):
    async def scenario():
        async with DenseTactSensor("dt0", str(avi), calibration, fps=20.0) as sensor:
            loop = asyncio.get_running_loop()
            await sensor.read(timeout=2.0)
            t0 = loop.time()
            for _ in range(6):
                await sensor.read(timeout=2.0)
            return loop.time() - t0

    elapsed = run(scenario())
    assert 0.22 <= elapsed <= 1.5, elapsed  # 6 frames at 20 Hz = 0.3 s


def test_image_sequence_and_loop_after_end(tmp_path, calibration):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i:04d}.png"), gel_frame(i))

    async def scenario():
        async with DenseTactSensor("dt0", str(tmp_path / "f%04d.png"), calibration, fps=100.0) as sensor:
            frames = [await sensor.read(timeout=2.0) for _ in range(7)]
            return frames

    frames = run(scenario())
    # PNG is lossless: the exact crop of each frame, looping 0, 1, 2, 0, ...
    mask = calibration.mask()
    for f in frames:
        want = gel_frame((f.provenance.seq - 1) % 3)[60:700, 200:840, ::-1]
        assert np.array_equal(f.image[mask], want[mask])


def test_end_of_stream_is_survived_by_reopening(tmp_path, calibration):
    path = write_mjpg_avi(tmp_path / "short.avi", 2)

    async def scenario():
        sensor = DenseTactSensor("dt0", str(path), calibration, fps=100.0, reopen_backoff_s=(0.01, 0.05))
        sensor.source.loop_file = False  # a stream that ends = an unplugged camera
        async with sensor:
            for _ in range(6):
                await sensor.read(timeout=3.0)
            assert sensor.reopens >= 1
            assert "no frame" in str(sensor.last_error)

    run(scenario())


def test_wrong_frame_size_is_a_data_error_at_connect(tmp_path, calibration):
    path = write_mjpg_avi(tmp_path / "small.avi", 2, size=(640, 480))

    async def scenario():
        sensor = DenseTactSensor("dt0", str(path), calibration)
        with pytest.raises(DataError, match=r"small\.avi.*640x480, expected 1024x768"):
            await sensor.connect()
        assert not sensor.connected

    run(scenario())


def test_nonexistent_paths_name_the_path(calibration):
    async def scenario():
        for path in ("/dev/v4l/by-id/usb-DenseTact-nope-video-index0", "/tmp/nbs-no-such-video.avi"):
            sensor = DenseTactSensor("dt0", path, calibration)
            with pytest.raises(DeviceUnavailableError, match=path):
                await sensor.connect()

    run(scenario())


def test_enumeration_index_paths_are_refused_unless_allowed(calibration):
    with pytest.raises(ConfigError, match=r"tactile\.device_path: '/dev/video0'.*by-id"):
        DenseTactSensor("dt0", "/dev/video0", calibration)
    assert DenseTactSensor("dt0", "/dev/video0", calibration, allow_index_path=True).source.kind == "v4l2"
    assert classify_path("/dev/v4l/by-id/usb-x-video-index0") == "v4l2"
    with pytest.raises(ConfigError, match="not a V4L2 path"):
        classify_path("/dev/sda")


def test_from_config_via_registry(tmp_path, avi):
    cal_path = write_json(tmp_path / "dt.json", densetact_calibration_dict())
    cfg = parse_config({"tactile": {"type": "densetact", "id": "touch", "device_path": str(avi),
                                    "calibration_file": str(cal_path), "fps": 50.0}})
    sensor = registry.create("tactile", cfg, {})
    assert isinstance(sensor, DenseTactSensor)
    assert (sensor.device_id, sensor.source.settings.fps, sensor.source.settings.exposure) == ("touch", 50.0, 156)
    assert (sensor.source.settings.width, sensor.source.settings.height, sensor.source.settings.fourcc) == (
        1024, 768, "MJPG")
    with pytest.raises(ConfigError, match="tactile.calibration_file"):
        DenseTactSensor.from_config(parse_config({"tactile": {"type": "densetact", "device_path": str(avi)}}), {})
    with pytest.raises(DataError, match="nope.json"):
        DenseTactSensor.from_config(parse_config({"tactile": {
            "type": "densetact", "device_path": str(avi), "calibration_file": str(tmp_path / "nope.json")}}), {})


def test_probe_reports_v4l2_paths():
    res = registry.probe(registry.find_backend("tactile", "densetact"))
    assert res.usable
    assert all(d.startswith("/dev/v4l/by-id/") for d in res.devices)


def test_close_stops_the_worker(avi, calibration):
    async def scenario():
        sensor = DenseTactSensor("dt0", str(avi), calibration, fps=100.0)
        async with sensor:
            await sensor.read(timeout=2.0)
            thread = sensor._thread
        assert thread is not None and not thread.is_alive()
        await wait_until(lambda: sensor.source._cap is None, 1.0, "capture released")

    run(scenario())
