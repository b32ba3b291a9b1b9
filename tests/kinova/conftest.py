"""Shared helpers for the Kortex tests: a twin on an ephemeral 127.0.0.1 port and a client connected to it."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import pytest

from nbs_edge.config import ArmConfig
from nbs_edge.drivers.kinova.client import KortexClient
from nbs_edge.drivers.kinova.codec import FrameHeader, KortexFrame, TcpDeframer, decode_frame, encode_tcp
from nbs_edge.drivers.kinova.limits import MotionLimits
from nbs_edge.sims.kortex_server import KortexTwinServer, TwinFaults
from nbs_edge.sims.kortex_twin_arm import TwinArm, shared_kinematics

USER, PASSWORD = "tw1n-operator", "s3cret-for-the-twin-only"


def run(coro, timeout: float = 30.0):
    """One scenario on a fresh loop with a deadline: a hang fails the test."""
    return asyncio.run(asyncio.wait_for(coro, timeout))


@pytest.fixture(scope="session")
def kin():
    return shared_kinematics()


@contextlib.asynccontextmanager
async def twin_and_client(*, faults: TwinFaults | None = None, udp: bool = False, arm_cfg: ArmConfig | None = None,
                          connection_inactivity_ms: int = 2000, **client_kw) -> AsyncIterator[
                              tuple[KortexTwinServer, KortexClient]]:
    kin = shared_kinematics()
    async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin), faults=faults) as twin:
        limits = MotionLimits.from_arm_config(arm_cfg or ArmConfig(), kin)
        client = KortexClient("127.0.0.1", twin.port, udp_port=twin.udp_port, limits=limits, **client_kw)
        await client.connect(USER, PASSWORD, udp=udp, connection_inactivity_ms=connection_inactivity_ms)
        try:
            yield twin, client
        finally:
            await client.close()


async def raw_exchange(port: int, data: bytes, timeout: float = 2.0) -> list[KortexFrame]:
    """Write raw bytes to the twin, return the frames it answers with (until silence for 0.3 s)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(data)
    await writer.drain()
    deframer = TcpDeframer()
    frames: list[KortexFrame] = []
    try:
        while True:
            chunk = await asyncio.wait_for(reader.read(65536), 0.3 if frames else timeout)
            if not chunk:
                break
            frames += [decode_frame(f, check_uid=False) for f in deframer.feed(chunk) if isinstance(f, bytes)]
    except TimeoutError:
        pass
    writer.close()
    return frames


def request_bytes(uid: int, payload: bytes = b"", message_id: int = 1, **kw) -> bytes:
    return encode_tcp(KortexFrame(FrameHeader.for_uid(1, uid, message_id=message_id, **kw), payload))
