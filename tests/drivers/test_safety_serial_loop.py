"""SerialSafetyIO over pyserial's loop:// (the port echoes what the driver writes, like a dumb box)."""

from __future__ import annotations

import asyncio

import pytest
import serial
from driver_test_utils import run, wait_until

from nbs_edge.config import parse_config
from nbs_edge.drivers.safety_serial import SerialSafetyIO, encode_line
from nbs_edge.hal import SafetyEventKind, SafetyIO
from nbs_edge.hal.errors import ConfigError, DeviceUnavailableError, NotConnectedError, StaleReadingError


class CapturingFactory:
    """serial_for_url, keeping the opened port so the test can inject bytes into the loop."""

    def __init__(self) -> None:
        self.ports: list[serial.SerialBase] = []

    def __call__(self, url: str, **kw):
        port = serial.serial_for_url(url, **kw)
        self.ports.append(port)
        return port


def make(factory=None, **kw) -> SerialSafetyIO:
    return SerialSafetyIO("safety-loop", "loop://", heartbeat_period_s=kw.pop("period", 0.02),
                          heartbeat_timeout_s=kw.pop("timeout", 0.5), serial_factory=factory, **kw)


def test_echoed_heartbeats_keep_it_armed_and_events_flow():
    fac = CapturingFactory()

    async def scenario():
        box = make(fac)
        assert isinstance(box, SafetyIO)
        with pytest.raises(NotConnectedError):
            box.latest(1.0)
        async with box:
            assert not box.estopped and box.heartbeat_alive
            port = fac.ports[0]
            port.write(encode_line("ESTOP 1"))
            ev = await box.read(timeout=2.0)
            assert ev.kind is SafetyEventKind.ESTOP_PRESSED and box.estopped
            assert ev.provenance.device_id == "safety-loop"
            port.write(encode_line("ESTOP 0"))
            ev2 = await box.read(timeout=2.0)
            assert ev2.kind is SafetyEventKind.ESTOP_RELEASED and not box.estopped
            assert ev2.provenance.seq > ev.provenance.seq
            port.write(encode_line("BTN capture"))
            ev3 = await box.read(timeout=2.0)
            assert (ev3.kind, ev3.detail) == (SafetyEventKind.BUTTON, "capture")
            assert box.latest(max_age=5.0) is ev3
            with pytest.raises(StaleReadingError):
                box.latest(max_age=0.0)
            assert box.protocol_errors == 0

    run(scenario())


def test_garbage_is_counted_not_fatal():
    fac = CapturingFactory()

    async def scenario():
        async with make(fac) as box:
            port = fac.ports[0]
            port.write(b"\x00\xffnoise\n" + b"HB 1*00\n" + b"Z" * 500 + b"\n" + b"ESTOP 9*00\n")
            await wait_until(lambda: box.protocol_errors >= 4, 2.0, "four protocol errors")
            assert "checksum" in box.last_protocol_error or "longer" in box.last_protocol_error
            port.write(encode_line("BTN after_noise"))
            ev = await box.read(timeout=2.0)
            assert ev.detail == "after_noise"
            assert not box.estopped  # heartbeats still flowed through the noise

    run(scenario())


def test_unsolicited_heartbeat_seq_is_rejected():
    fac = CapturingFactory()

    async def scenario():
        async with make(fac) as box:
            before = box.protocol_errors
            fac.ports[0].write(encode_line("HB 999999"))
            await wait_until(lambda: box.protocol_errors > before, 2.0, "a protocol error")
            assert "not a heartbeat sent recently" in box.last_protocol_error

    run(scenario())


def test_read_times_out_typed():
    async def scenario():
        async with make() as box:
            with pytest.raises(TimeoutError):
                await box.read(timeout=0.05)

    run(scenario())


def test_missing_port_is_device_unavailable_naming_it():
    async def scenario():
        box = SerialSafetyIO("s", "/dev/nbs-no-such-tty", heartbeat_period_s=0.02, heartbeat_timeout_s=0.1)
        with pytest.raises(DeviceUnavailableError, match="/dev/nbs-no-such-tty"):
            await box.connect()
        assert not box.connected

    run(scenario())


def test_from_config_and_bad_timings():
    cfg = parse_config({"safety": {"type": "serial", "port": "loop://", "heartbeat_period_s": 0.05,
                                   "heartbeat_timeout_s": 0.3}})
    box = SerialSafetyIO.from_config(cfg, {})
    assert (box.port_url, box.heartbeat_period_s, box.heartbeat_timeout_s) == ("loop://", 0.05, 0.3)
    with pytest.raises(ConfigError, match="safety.port"):
        SerialSafetyIO.from_config(parse_config({"safety": {"type": "serial"}}), {})
    with pytest.raises(ConfigError, match="heartbeat_timeout_s"):
        SerialSafetyIO("s", "loop://", heartbeat_period_s=0.5, heartbeat_timeout_s=0.2)


def test_probe_reports_pyserial_present():
    res = SerialSafetyIO.probe()
    assert res.usable
    assert all("tty" in d for d in res.devices)


def test_heartbeat_is_sent_at_the_configured_period():
    fac = CapturingFactory()

    async def scenario():
        async with make(fac, period=0.02) as box:
            first = box._seq
            await asyncio.sleep(0.5)
            sent = box._seq - first
        # 25 expected; generous bounds for a loaded 2-core machine
        assert 12 <= sent <= 30

    run(scenario())
