"""Every TactileSensor implementation behaves the same."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.hal import NotConnectedError, StaleReadingError, TactileFrame, TactileSensor
from tests.contract.conftest import made, run


def test_tactile_reads(tactile_factory):
    async def scenario():
        async with made(tactile_factory) as sensor:
            assert isinstance(sensor, TactileSensor)
            with pytest.raises(NotConnectedError):
                await sensor.read(timeout=1.0)
            async with sensor:
                f1 = await sensor.read(timeout=10.0)
                f2 = await sensor.read(timeout=10.0)
                assert isinstance(f1, TactileFrame) and f1.image.dtype == np.uint8
                assert f1.provenance.device_id == sensor.device_id
                assert f2.provenance.seq > f1.provenance.seq
                assert f1.calibration_id
                assert sensor.latest(max_age=60.0).provenance.seq >= f2.provenance.seq
                with pytest.raises(StaleReadingError):
                    sensor.latest(max_age=0.0)
            assert not sensor.connected
            await sensor.close()

    run(scenario())
