"""Every RgbdCamera implementation behaves the same (read/latest/lifecycle/provenance)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from nbs_edge.hal import NotConnectedError, RgbdCamera, RgbdFrame, StaleReadingError
from tests.contract.conftest import made, run


def test_is_an_rgbd_camera(camera_factory):
    async def scenario():
        async with made(camera_factory) as cam:
            assert isinstance(cam, RgbdCamera)
            assert not cam.connected

    run(scenario())


def test_read_before_connect_raises(camera_factory):
    async def scenario():
        async with made(camera_factory) as cam:
            with pytest.raises(NotConnectedError):
                await cam.read(timeout=1.0)

    run(scenario())


def test_fresh_reads_have_provenance_and_valid_images(camera_factory):
    async def scenario():
        async with made(camera_factory) as cam:
            await cam.connect()
            await cam.connect()  # idempotent
            before = time.monotonic_ns()
            f1 = await cam.read(timeout=10.0)
            f2 = await cam.read(timeout=10.0)
            for f in (f1, f2):
                assert isinstance(f, RgbdFrame)
                assert f.provenance.device_id == cam.device_id
                assert f.color.shape == (cam.intrinsics.height, cam.intrinsics.width, 3)
                assert f.depth.dtype == np.float32 and np.all(np.isfinite(f.depth))
                assert f.intrinsics == cam.intrinsics
            # provenance: monotonic host time taken at arrival, strictly fresh readings
            assert f2.provenance.seq > f1.provenance.seq
            assert before - 5_000_000_000 < f1.provenance.t_host_ns <= f2.provenance.t_host_ns <= time.monotonic_ns()

    run(scenario())


def test_latest_never_blocks_and_detects_staleness(camera_factory):
    async def scenario():
        async with made(camera_factory) as cam:
            await cam.connect()
            frame = await cam.read(timeout=10.0)
            got = cam.latest(max_age=60.0)
            assert got.provenance.seq >= frame.provenance.seq
            t0 = time.perf_counter()
            with pytest.raises(StaleReadingError):
                cam.latest(max_age=0.0)
            assert time.perf_counter() - t0 < 0.05

    run(scenario())


def test_close_is_idempotent_and_guards_reads(camera_factory):
    async def scenario():
        async with made(camera_factory) as cam:
            await cam.connect()
            await cam.read(timeout=10.0)
            await cam.close()
            await cam.close()
            assert not cam.connected
            with pytest.raises(NotConnectedError):
                await cam.read(timeout=1.0)

    run(scenario())
