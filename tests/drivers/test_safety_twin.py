"""SerialSafetyIO against the socket twin of the box (pyserial socket://): the injectable faults."""

from __future__ import annotations

import time

import pytest
from driver_test_utils import run, wait_until

from nbs_edge import registry
from nbs_edge.config import parse_config
from nbs_edge.drivers.safety_serial import SerialSafetyIO
from nbs_edge.hal import SafetyEventKind
from nbs_edge.sims.safety_twin import SafetyBoxTwin, TwinSafetyIO


@pytest.fixture
def twin():
    with SafetyBoxTwin() as t:
        yield t


def make(twin: SafetyBoxTwin, timeout: float = 0.5) -> SerialSafetyIO:
    return SerialSafetyIO("safety-twin", twin.url, heartbeat_period_s=0.03, heartbeat_timeout_s=timeout)


def test_twin_listens_on_loopback_only(twin):
    assert twin.host == "127.0.0.1" and twin.url.startswith("socket://127.0.0.1:")


def test_estop_press_release_and_buttons(twin):
    async def scenario():
        async with make(twin) as box:
            assert not box.estopped and twin.heartbeats_received >= 1
            twin.press_estop()
            ev = await box.read(timeout=2.0)
            assert ev.kind is SafetyEventKind.ESTOP_PRESSED and box.estopped
            twin.release_estop()
            assert (await box.read(timeout=2.0)).kind is SafetyEventKind.ESTOP_RELEASED
            assert not box.estopped
            twin.press_button("capture")
            ev = await box.read(timeout=2.0)
            assert (ev.kind, ev.detail) == (SafetyEventKind.BUTTON, "capture")

    run(scenario())


def test_estop_held_at_connect_is_reported(twin):
    twin.press_estop()  # no client yet: the state is sent after the first heartbeat

    async def scenario():
        async with make(twin) as box:
            await wait_until(lambda: box.estopped and box.heartbeat_alive, 2.0, "e-stop from the box")

    run(scenario())


def test_silent_box_counts_as_estop_within_the_timeout(twin):
    async def scenario():
        async with make(twin, timeout=0.3) as box:
            assert not box.estopped
            twin.answer_heartbeats = False
            t0 = time.monotonic()
            ev = await box.read(timeout=2.0)
            elapsed = time.monotonic() - t0
            assert ev.kind is SafetyEventKind.HEARTBEAT_LOST and box.estopped
            assert 0.25 <= elapsed <= 1.5, elapsed
            twin.answer_heartbeats = True
            ev = await box.read(timeout=2.0)
            assert ev.kind is SafetyEventKind.ESTOP_RELEASED and "heartbeat" in ev.detail
            assert not box.estopped

    run(scenario())


def test_garbage_from_the_box_is_counted(twin):
    async def scenario():
        async with make(twin) as box:
            twin.send_raw(b"\xde\xad\xbe\xef\n" + b"ESTOP 1*00\n" + b"partial-line-without-end")
            await wait_until(lambda: box.protocol_errors >= 2, 2.0, "protocol errors")
            twin.send_raw(b"\n")
            await wait_until(lambda: box.protocol_errors >= 3, 2.0, "the partial line rejected")
            assert not box.estopped  # a corrupted ESTOP line is not acted on
            twin.press_button("ok")
            assert (await box.read(timeout=2.0)).detail == "ok"

    run(scenario())


def test_dropped_connection_estops_then_reconnects(twin):
    async def scenario():
        async with make(twin, timeout=0.3) as box:
            twin.drop_connection()
            await wait_until(lambda: box.estopped, 2.0, "e-stop after the drop")
            await wait_until(lambda: not box.estopped, 5.0, "heartbeats after reopening the port")
            assert box.reopens >= 1 and twin.connections >= 2

    run(scenario())


def test_box_that_never_answers_connects_estopped():
    with SafetyBoxTwin() as twin:
        twin.answer_heartbeats = False

        async def scenario():
            async with make(twin, timeout=0.1) as box:
                assert box.estopped
                ev = await box.read(timeout=2.0)
                assert ev.kind is SafetyEventKind.HEARTBEAT_LOST and "never answered" in ev.detail

        run(scenario())


def test_sim_backend_from_registry_owns_its_twin():
    cfg = parse_config({"safety": {"type": "sim", "heartbeat_period_s": 0.03, "heartbeat_timeout_s": 0.5}})
    ctx: dict = {}
    box = registry.create("safety", cfg, ctx)
    assert isinstance(box, TwinSafetyIO) and ctx["safety_twin"] is box.twin

    async def scenario():
        async with box:
            assert not box.estopped
            box.twin.press_estop()
            assert (await box.read(timeout=2.0)).kind is SafetyEventKind.ESTOP_PRESSED
        assert not box.twin.running

    run(scenario())


def test_probe_of_the_twin_backend():
    res = registry.probe(registry.find_backend("safety", "sim"))
    assert res.usable and "twin" in res.reason
