"""Every SafetyIO implementation behaves the same."""

from __future__ import annotations

import pytest

from nbs_edge.hal import NotConnectedError, SafetyIO
from tests.contract.conftest import made, run


def test_safety_lifecycle(safety_factory):
    async def scenario():
        async with made(safety_factory) as box:
            assert isinstance(box, SafetyIO)
            with pytest.raises(NotConnectedError):
                await box.read(timeout=0.5)
            await box.connect()
            await box.connect()
            assert box.estopped is False
            await box.close()
            await box.close()
            assert not box.connected

    run(scenario())
