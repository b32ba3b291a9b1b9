"""Socket twin of the serial e-stop box: speaks the line protocol of ``drivers/safety_serial.py``.

It listens on 127.0.0.1 (TCP); the real driver reaches it through pyserial's
``socket://127.0.0.1:PORT`` URL, so the whole driver runs unchanged. Faults to inject:
stop answering heartbeats, press/release the e-stop, press a button, send raw garbage,
drop the connection.

``TwinSafetyIO`` (registry ``safety.type = "sim"``) is the real driver wired to a twin it owns.
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import Any

from nbs_edge.drivers.safety_serial import (
    BoxMessage,
    LineSplitter,
    SerialSafetyIO,
    encode_message,
    parse_line,
)
from nbs_edge.hal.errors import ProtocolError
from nbs_edge.hal.probe import ProbeResult

log = logging.getLogger(__name__)


class SafetyBoxTwin:
    """A threaded one-client-at-a-time TCP server that behaves like the e-stop box."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host = host
        self._requested_port = port
        self.port = 0
        self.answer_heartbeats = True
        self.heartbeats_received = 0
        self.host_errors = 0
        self.connections = 0
        self._estop = False
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """pyserial URL of this twin."""
        return f"socket://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def estop_pressed(self) -> bool:
        return self._estop

    def start(self) -> SafetyBoxTwin:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self._requested_port))
        srv.listen(1)
        srv.settimeout(0.05)
        self._server = srv
        self.port = srv.getsockname()[1]
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="safety-twin", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._server is not None:
            self._server.close()
            self._server = None

    def __enter__(self) -> SafetyBoxTwin:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ fault injection

    def press_estop(self) -> None:
        self._estop = True
        self._send(encode_message(BoxMessage("ESTOP", True)))

    def release_estop(self) -> None:
        self._estop = False
        self._send(encode_message(BoxMessage("ESTOP", False)))

    def press_button(self, name: str) -> None:
        self._send(encode_message(BoxMessage("BTN", name)))

    def send_raw(self, data: bytes) -> None:
        """Bytes exactly as given (garbage, partial lines, bad checksums)."""
        self._send(data)

    def drop_connection(self) -> None:
        with self._lock:
            client, self._client = self._client, None
        if client is not None:
            client.close()

    # ------------------------------------------------------------------ server

    def _send(self, data: bytes) -> None:
        with self._lock:
            client = self._client
            if client is None:
                return
            try:
                client.sendall(data)
            except OSError as exc:
                log.info("safety twin: send failed: %s", exc)

    def _serve(self) -> None:
        assert self._server is not None
        while not self._stop.is_set():
            try:
                client, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            client.settimeout(0.05)
            with self._lock:
                self._client = client
            self.connections += 1
            self._talk(client)
            with self._lock:
                if self._client is client:
                    self._client = None
            client.close()

    def _talk(self, client: socket.socket) -> None:
        splitter = LineSplitter()
        first = True
        while not self._stop.is_set():
            try:
                data = client.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            for item in splitter.feed(data):
                try:
                    if isinstance(item, ProtocolError):
                        raise item
                    msg = parse_line(item)
                except ProtocolError:
                    self.host_errors += 1
                    continue
                if msg.verb != "HB":
                    self.host_errors += 1
                    continue
                self.heartbeats_received += 1
                if self.answer_heartbeats:
                    self._send(encode_message(msg))
                    if first:
                        self._send(encode_message(BoxMessage("ESTOP", self._estop)))
                        first = False


class TwinSafetyIO(SerialSafetyIO):
    """The real serial driver talking to a :class:`SafetyBoxTwin` that it starts and stops."""

    def __init__(self, device_id: str, twin: SafetyBoxTwin, heartbeat_period_s: float = 0.1,
                 heartbeat_timeout_s: float = 0.5) -> None:
        super().__init__(device_id, "socket://127.0.0.1:0", heartbeat_period_s=heartbeat_period_s,
                         heartbeat_timeout_s=heartbeat_timeout_s)
        self.twin = twin

    @classmethod
    def from_config(cls, cfg: Any, context: dict[str, Any]) -> TwinSafetyIO:
        s = cfg.safety
        twin = context.setdefault("safety_twin", SafetyBoxTwin())
        return cls(s.id, twin, s.heartbeat_period_s, s.heartbeat_timeout_s)

    @classmethod
    def probe(cls) -> ProbeResult:
        return ProbeResult(True, "twin (always available)")

    async def _open(self) -> None:
        if not self.twin.running:
            self.twin.start()
        self.port_url = self.twin.url
        await super()._open()

    async def _close(self) -> None:
        await super()._close()
        self.twin.stop()


__all__ = ["SafetyBoxTwin", "TwinSafetyIO"]
