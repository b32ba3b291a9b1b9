"""Serial e-stop / trigger box: heartbeat out, e-stop and button events in (pyserial).

Wire protocol (ASCII lines, one message per line)::

    line  := BODY "*" CS "\\n"          ("\\r\\n" accepted); at most 64 bytes with the terminator
    CS    := two upper-case hex digits: XOR of every byte of BODY
    BODY  := "HB " SEQ                 host -> box: heartbeat, every heartbeat_period_s, SEQ += 1
           | "HB " SEQ                 box -> host: echo of a heartbeat it received (liveness)
           | "ESTOP 1" | "ESTOP 0"     box -> host: e-stop pressed / released; sent on every change
                                       and after the first heartbeat of a connection
           | "BTN " NAME               box -> host: trigger button NAME ([A-Za-z0-9_-]{1,16}) pressed
    SEQ   := decimal 0 .. 2**31 - 1 (wraps to 0)

Example: ``HB 7*1D\\n``, ``ESTOP 1*4C\\n``, ``BTN capture*1C\\n``.

Anything else (bad checksum, unknown verb, extra fields, non-ASCII, overlong line) is a
:class:`ProtocolError`: logged, counted in ``protocol_errors`` and dropped; it never stops the
reader. The host is *e-stopped* while the box reports ESTOP 1, before the first heartbeat reply
and whenever no heartbeat reply has come back for ``heartbeat_timeout_s`` (a cut cable, a hung
box or a USB drop all count as an e-stop). A broken port is reopened with back-off.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.errors import ConfigError, DeviceUnavailableError, MissingExtraError, ProtocolError
from nbs_edge.hal.probe import ProbeResult
from nbs_edge.hal.readings import Provenance, SafetyEvent, SafetyEventKind

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 64
SEQ_MODULO = 2**31
_SEQ_RE = re.compile(r"(0|[1-9][0-9]{0,9})")
_NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,16}")
_RECENT_HEARTBEATS = 64  # a reply must echo one of the last this many heartbeats sent


# --------------------------------------------------------------------------- codec


@dataclass(frozen=True)
class BoxMessage:
    """One parsed line: ``HB`` (value: seq), ``ESTOP`` (value: pressed) or ``BTN`` (value: name)."""

    verb: Literal["HB", "ESTOP", "BTN"]
    value: int | bool | str


def checksum(body: bytes) -> int:
    cs = 0
    for b in body:
        cs ^= b
    return cs


def encode_line(body: str) -> bytes:
    """``body`` framed with its checksum and newline, e.g. ``encode_line("HB 7") == b"HB 7*1D\\n"``."""
    raw = body.encode("ascii")
    line = raw + b"*%02X\n" % checksum(raw)
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(f"safety line too long ({len(line)} > {MAX_LINE_BYTES} bytes): {body!r}")
    return line


def encode_message(msg: BoxMessage) -> bytes:
    if msg.verb == "ESTOP":
        return encode_line(f"ESTOP {1 if msg.value else 0}")
    return encode_line(f"{msg.verb} {msg.value}")


def parse_line(line: bytes) -> BoxMessage:
    """Strictly parse one line (with or without its terminator); ProtocolError says what is wrong."""
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(f"safety line longer than {MAX_LINE_BYTES} bytes")
    stripped = line.rstrip(b"\n")
    stripped = stripped[:-1] if stripped.endswith(b"\r") else stripped
    try:
        text = stripped.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"safety line is not ASCII: {line[:32]!r}") from None
    if not text.isprintable():
        raise ProtocolError(f"safety line has control characters: {line[:32]!r}")
    body, star, cs_text = text.rpartition("*")
    if not star or len(cs_text) != 2 or not all(c in "0123456789ABCDEF" for c in cs_text):
        raise ProtocolError(f"safety line lacks a '*XX' checksum: {text!r}")
    if int(cs_text, 16) != checksum(body.encode("ascii")):
        raise ProtocolError(f"safety line checksum mismatch (got {cs_text}, want "
                            f"{checksum(body.encode('ascii')):02X}): {text!r}")
    parts = body.split(" ")
    if len(parts) != 2:
        raise ProtocolError(f"safety line needs 'VERB ARG': {body!r}")
    verb, arg = parts
    if verb == "HB":
        if not _SEQ_RE.fullmatch(arg) or int(arg) >= SEQ_MODULO:
            raise ProtocolError(f"safety HB: bad sequence number {arg!r}")
        return BoxMessage("HB", int(arg))
    if verb == "ESTOP":
        if arg not in ("0", "1"):
            raise ProtocolError(f"safety ESTOP: value must be 0 or 1, got {arg!r}")
        return BoxMessage("ESTOP", arg == "1")
    if verb == "BTN":
        if not _NAME_RE.fullmatch(arg):
            raise ProtocolError(f"safety BTN: bad button name {arg!r}")
        return BoxMessage("BTN", arg)
    raise ProtocolError(f"safety line: unknown verb {verb!r}")


class LineSplitter:
    """Bytes in, complete lines out; an overlong line is dropped whole (the buffer stays bounded)."""

    def __init__(self, max_line: int = MAX_LINE_BYTES) -> None:
        self.max_line = max_line
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes | ProtocolError]:
        out: list[bytes | ProtocolError] = []
        self._buf += data
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > self.max_line:
                    if not self._discarding:
                        out.append(ProtocolError(f"safety line longer than {self.max_line} bytes (dropped)"))
                    self._discarding = True
                    self._buf.clear()
                return out
            line = bytes(self._buf[: nl + 1])
            del self._buf[: nl + 1]
            if self._discarding:
                self._discarding = False
                continue
            if len(line) > self.max_line:
                out.append(ProtocolError(f"safety line longer than {self.max_line} bytes (dropped)"))
                continue
            out.append(line)


# --------------------------------------------------------------------------- driver


def _import_serial() -> Any:
    try:
        import serial
    except ModuleNotFoundError as exc:
        raise MissingExtraError("serial safety I/O", "pyserial", "dev") from exc
    return serial


class SerialSafetyIO(DeviceBase):
    """HAL ``SafetyIO`` over a pyserial URL (``/dev/ttyACM0``, ``loop://``, ``socket://127.0.0.1:P``)."""

    kind = "safety"

    def __init__(self, device_id: str, port: str, baudrate: int = 115200, heartbeat_period_s: float = 0.1,
                 heartbeat_timeout_s: float = 0.5, reopen_backoff_s: tuple[float, float] = (0.2, 2.0),
                 serial_factory: Callable[..., Any] | None = None) -> None:
        super().__init__(device_id)
        if heartbeat_timeout_s <= heartbeat_period_s:
            raise ConfigError(f"safety.heartbeat_timeout_s ({heartbeat_timeout_s}) must exceed "
                              f"safety.heartbeat_period_s ({heartbeat_period_s})")
        self.port_url = port
        self.baudrate = baudrate
        self.heartbeat_period_s = heartbeat_period_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.reopen_backoff_s = reopen_backoff_s
        self._serial_factory = serial_factory
        self._buffer: ReadingBuffer[SafetyEvent] = ReadingBuffer(device_id)
        self._state_lock = threading.Lock()
        self._publish_lock = threading.Lock()
        self._port: Any = None
        self._port_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._seq = 0
        self._event_seq = 0
        self._sent: deque[int] = deque(maxlen=_RECENT_HEARTBEATS)
        self._box_estop = False
        self._hb_alive = False
        self._last_hb_ns = 0
        self._first_hb = threading.Event()
        self._never_reported = False
        self.protocol_errors = 0
        self.last_protocol_error: str = ""
        self.reopens = 0
        self.history: deque[SafetyEvent] = deque(maxlen=256)  # every event, oldest first

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(cls, cfg: Any, context: dict[str, Any]) -> SerialSafetyIO:
        s = cfg.safety
        if not s.port:
            raise ConfigError("safety.port: required for the serial backend (e.g. /dev/ttyACM0 or loop://)")
        return cls(s.id, s.port, s.baudrate, s.heartbeat_period_s, s.heartbeat_timeout_s)

    @classmethod
    def probe(cls) -> ProbeResult:
        """pyserial present; serial ports that look like a USB safety box (ttyACM/ttyUSB)."""
        try:
            _import_serial()
            from serial.tools import list_ports
        except MissingExtraError as exc:
            return ProbeResult(False, str(exc))
        ports = [f"{p.device} ({p.description})" for p in list_ports.comports()
                 if "ttyACM" in p.device or "ttyUSB" in p.device]
        return ProbeResult(True, "" if ports else "no USB serial ports found", ports)

    # ------------------------------------------------------------------ state

    @property
    def estopped(self) -> bool:
        """True while the box reports ESTOP 1 or the heartbeat is not (or no longer) answered."""
        with self._state_lock:
            return self._box_estop or not self._hb_alive

    @property
    def heartbeat_alive(self) -> bool:
        with self._state_lock:
            return self._hb_alive

    async def read(self, timeout: float) -> SafetyEvent:
        self._require_connected()
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> SafetyEvent:
        self._require_connected()
        return self._buffer.latest(max_age)

    # ------------------------------------------------------------------ lifecycle

    def _open_port(self) -> Any:
        serial = _import_serial()
        factory = self._serial_factory or serial.serial_for_url
        try:
            return factory(self.port_url, baudrate=self.baudrate, timeout=0.05, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceUnavailableError(f"safety '{self.device_id}': cannot open serial port "
                                         f"'{self.port_url}': {exc}") from exc

    async def _open(self) -> None:
        self._buffer.bind(asyncio.get_running_loop())
        self._port = await asyncio.to_thread(self._open_port)
        self._stop.clear()
        self._first_hb.clear()
        with self._state_lock:
            self._hb_alive = False
            self._box_estop = False
            self._never_reported = False
            self._last_hb_ns = time.monotonic_ns()
        self._threads = [
            threading.Thread(target=self._reader_loop, name=f"{self.device_id}-reader", daemon=True),
            threading.Thread(target=self._heartbeat_loop, name=f"{self.device_id}-heartbeat", daemon=True),
        ]
        for t in self._threads:
            t.start()
        # A box that answers is confirmed before connect() returns; one that does not is e-stopped.
        await asyncio.to_thread(self._first_hb.wait, self.heartbeat_timeout_s)

    async def _close(self) -> None:
        self._stop.set()
        for t in self._threads:
            await asyncio.to_thread(t.join, 2.0)
        self._threads = []
        with self._port_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:  # noqa: BLE001 - closing a dead port must not fail teardown
                log.warning("safety %s: closing %s failed: %s", self.device_id, self.port_url, exc)

    # ------------------------------------------------------------------ worker threads

    def _publish(self, kind: SafetyEventKind, detail: str = "") -> None:
        with self._publish_lock:  # reader and heartbeat threads both publish
            self._event_seq += 1
            event = SafetyEvent(kind, Provenance.now(self.device_id, self._event_seq), detail)
            self.history.append(event)
            self._buffer.publish(event)  # in seq order
        log.info("safety %s: %s %s", self.device_id, kind.value, detail)

    def _count_protocol_error(self, exc: ProtocolError) -> None:
        self.protocol_errors += 1
        self.last_protocol_error = str(exc)
        if self.protocol_errors <= 10 or self.protocol_errors % 100 == 0:
            log.warning("safety %s: %s (%d protocol errors so far)", self.device_id, exc, self.protocol_errors)

    def _port_broken(self, exc: BaseException) -> None:
        """Close a failed port; the reader reopens it with back-off (heartbeat loss e-stops meanwhile)."""
        with self._port_lock:
            port, self._port = self._port, None
        if port is not None:
            log.error("safety %s: serial port %s failed: %s", self.device_id, self.port_url, exc)
            with contextlib.suppress(Exception):
                port.close()

    def _reopen_with_backoff(self) -> None:
        delay, max_delay = self.reopen_backoff_s
        while not self._stop.is_set():
            try:
                port = self._open_port()
            except DeviceUnavailableError as exc:
                log.warning("safety %s: %s; retrying in %.1f s", self.device_id, exc, delay)
                self._stop.wait(delay)
                delay = min(delay * 2, max_delay)
                continue
            with self._port_lock:
                self._port = port
            self.reopens += 1
            return

    def _reader_loop(self) -> None:
        splitter = LineSplitter()
        while not self._stop.is_set():
            with self._port_lock:
                port = self._port
            if port is None:
                self._reopen_with_backoff()
                splitter = LineSplitter()
                continue
            try:
                data = port.read(max(1, min(port.in_waiting, 4096)))
            except Exception as exc:  # noqa: BLE001 - vendor errors end here, as a broken port
                self._port_broken(exc)
                continue
            if not data:
                continue
            for item in splitter.feed(data):
                if isinstance(item, ProtocolError):
                    self._count_protocol_error(item)
                    continue
                try:
                    self._handle(parse_line(item))
                except ProtocolError as exc:
                    self._count_protocol_error(exc)

    def _handle(self, msg: BoxMessage) -> None:
        if msg.verb == "HB":
            with self._state_lock:
                if msg.value not in self._sent:
                    raise ProtocolError(f"safety HB {msg.value}: not a heartbeat sent recently")
                was_stopped = self._box_estop or not self._hb_alive
                recovered = not self._hb_alive and self._first_hb.is_set()
                self._hb_alive = True
                self._last_hb_ns = time.monotonic_ns()
                now_stopped = self._box_estop
            self._first_hb.set()
            if recovered:
                log.warning("safety %s: heartbeat restored", self.device_id)
            if was_stopped and not now_stopped and recovered:
                self._publish(SafetyEventKind.ESTOP_RELEASED, "heartbeat restored")
        elif msg.verb == "ESTOP":
            pressed = bool(msg.value)
            with self._state_lock:
                changed = pressed != self._box_estop
                self._box_estop = pressed
                hb_alive = self._hb_alive
            if changed and pressed:
                self._publish(SafetyEventKind.ESTOP_PRESSED, "box")
            elif changed and hb_alive:
                self._publish(SafetyEventKind.ESTOP_RELEASED, "box")
        else:
            self._publish(SafetyEventKind.BUTTON, str(msg.value))

    def _heartbeat_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            self._check_heartbeat_timeout()
            with self._port_lock:
                port = self._port
            if port is not None:
                with self._state_lock:
                    seq = self._seq
                    self._seq = (self._seq + 1) % SEQ_MODULO
                    self._sent.append(seq)
                try:
                    port.write(encode_line(f"HB {seq}"))
                except Exception as exc:  # noqa: BLE001
                    self._port_broken(exc)
            next_t += self.heartbeat_period_s
            self._stop.wait(max(0.0, next_t - time.monotonic()))
            if time.monotonic() - next_t > self.heartbeat_period_s:
                next_t = time.monotonic()  # we fell behind (suspended process): do not burst

    def _check_heartbeat_timeout(self) -> None:
        now = time.monotonic_ns()
        with self._state_lock:
            silent_s = (now - self._last_hb_ns) * 1e-9
            lost = self._hb_alive and silent_s > self.heartbeat_timeout_s
            never = not self._hb_alive and not self._first_hb.is_set() and silent_s > self.heartbeat_timeout_s
            if lost:
                self._hb_alive = False
        if lost:
            self._publish(SafetyEventKind.HEARTBEAT_LOST, f"no heartbeat reply for {silent_s:.3f} s")
        elif never and not self._never_reported:
            self._never_reported = True
            self._publish(SafetyEventKind.HEARTBEAT_LOST, f"box never answered on {self.port_url}")


__all__ = ["BoxMessage", "LineSplitter", "SerialSafetyIO", "checksum", "encode_line", "encode_message",
           "parse_line"]
