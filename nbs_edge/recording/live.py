"""The live view: a Foxglove WebSocket server (``foxglove-sdk``, the ``[live]`` extra) that streams what
the session MCAP records, as it is written, on the same topics with the same schemas and bytes.

:class:`~nbs_edge.recording.writer.SessionWriter` hands every message to :meth:`LiveSink.publish`,
which only puts it on a bounded queue (never blocking, whatever thread writes: the training thread
included); a sender thread passes them to the SDK. When the queue is full the oldest message is
dropped (and counted). The SDK keeps a bounded backlog per client as well and drops that client's
oldest messages, so a viewer that connects and never reads costs a bounded amount of memory and
never slows the run. Messages that describe state rather than events (the TF tree per child frame,
the URDF, the latest splat and scenes) are kept and sent again when a client subscribes, so a viewer
that connects mid-run sees the arm and the model at once.

The server binds 127.0.0.1 unless told otherwise; a port in use is an error before anything runs.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from nbs_edge.errors import ConfigError, import_extra
from nbs_edge.recording import topics

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
# topics whose latest message (per child frame for /tf) is sent again to a client that subscribes later
LATCHED = (topics.TF, topics.ROBOT_DESCRIPTION, topics.SPLAT, topics.SELECTION_SCENE, topics.VIEWS_SCENE)


def import_foxglove() -> Any:
    """The ``foxglove`` SDK module; MissingExtraError naming ``pip install 'nbs-edge[live]'`` when absent."""
    return import_extra("foxglove", "the live view (--live)", "foxglove-sdk", "live")


def check_port_free(host: str, port: int, what: str) -> None:
    """ConfigError when ``host:port`` cannot be bound (in use, or not an address of this host)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(f"{what}: cannot listen on {host}:{port} ({exc.strerror or exc}); "
                              "choose another port or stop what uses it") from None


@dataclass(frozen=True)
class _Advert:
    schema_name: str
    schema_encoding: str
    message_encoding: str
    schema_data: bytes


class LiveSink:
    """Foxglove WebSocket server fed from any thread by :meth:`publish` (see the module docstring).

    ``queue_messages`` / ``queue_bytes`` bound what waits for the sender thread; ``client_backlog`` is the
    SDK's per-client queue (messages). Use as a context manager or call :meth:`close`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, queue_messages: int = 256,
                 queue_bytes: int = 64 << 20, client_backlog: int = 256, name: str = "nbs-edge") -> None:
        foxglove = import_foxglove()
        self.host = host
        if port:
            check_port_free(host, port, "live view (--live-port)")
        self._fox = foxglove
        self._context = foxglove.Context()
        self._adverts: dict[str, _Advert] = {}
        self._channels: dict[str, Any] = {}
        self._latched: dict[tuple[str, str], tuple[bytes, int]] = {}
        self._lock = threading.Lock()
        self._queue: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._queued_bytes = 0
        self.queue_messages, self.queue_bytes = queue_messages, queue_bytes
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.published = 0  # messages offered by the writer
        self.sent = 0  # messages handed to the SDK
        self.dropped = 0  # messages dropped because the queue was full
        self.subscriptions = 0
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 server_listener=_listener(foxglove, self),
                                                 message_backlog_size=client_backlog)
        except RuntimeError as exc:  # the SDK's FoxgloveError: bind failures
            raise ConfigError(f"live view: cannot listen on {host}:{port} ({exc})") from None
        self.port = int(self._server.port)
        self._thread = threading.Thread(target=self._send_loop, name="nbs-live", daemon=True)
        self._thread.start()
        log.info("live view: Foxglove WebSocket server on ws://%s:%d", host, self.port)

    # ------------------------------------------------------------------ writer side (any thread, never blocks)

    def advertise(self, topic: str, schema_name: str, schema_encoding: str, message_encoding: str,
                  schema_data: bytes) -> None:
        """Declare a topic (called once per topic by the writer before its first message)."""
        with self._lock:
            self._adverts.setdefault(topic, _Advert(schema_name, schema_encoding, message_encoding, schema_data))

    def publish(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Queue one message; when the queue is full the oldest queued message is dropped."""
        with self._lock:
            self.published += 1
            self._queue.append((topic, data, log_time_ns))
            self._queued_bytes += len(data)
            while len(self._queue) > self.queue_messages or (self._queued_bytes > self.queue_bytes
                                                              and len(self._queue) > 1):
                _, old, _ = self._queue.popleft()
                self._queued_bytes -= len(old)
                self.dropped += 1
        self._wake.set()

    # ------------------------------------------------------------------ sender thread

    def _send_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            while True:
                with self._lock:
                    if not self._queue:
                        break
                    topic, data, t = self._queue.popleft()
                    self._queued_bytes -= len(data)
                try:
                    self._send(topic, data, t)
                except Exception:  # noqa: BLE001 - the live view must never take the run down
                    log.exception("live view: sending %s failed", topic)

    def _channel(self, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            with self._lock:
                ad = self._adverts.get(topic)
            if ad is None:
                return None
            schema = self._fox.Schema(name=ad.schema_name, encoding=ad.schema_encoding, data=ad.schema_data)
            ch = self._channels[topic] = self._fox.Channel(topic, schema=schema, message_encoding=ad.message_encoding,
                                                           context=self._context)
        return ch

    def _send(self, topic: str, data: bytes, t: int) -> None:
        ch = self._channel(topic)
        if ch is None:
            return
        if topic in LATCHED:
            with self._lock:
                self._latched[(topic, _latch_key(topic, data))] = (data, t)
        ch.log(data, log_time=t)
        self.sent += 1

    def _resend(self, topic: str) -> None:
        """Send the kept state messages of ``topic`` again (a client subscribed)."""
        with self._lock:
            kept = [v for (t, _), v in self._latched.items() if t == topic]
        ch = self._channels.get(topic)
        if ch is not None:
            for data, t in kept:
                ch.log(data, log_time=t)

    # ------------------------------------------------------------------ lifecycle

    @property
    def queued(self) -> int:
        return len(self._queue)

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait until the queue is empty (tests, a clean end); False on timeout."""
        end = time.monotonic() + timeout_s
        while self._queue and time.monotonic() < end:
            self._wake.set()
            time.sleep(0.01)
        return not self._queue

    def close(self) -> None:
        """Stop the sender thread and the server (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        try:
            self._server.stop()
        finally:
            log.info("live view: stopped (%d sent, %d dropped)", self.sent, self.dropped)

    def __enter__(self) -> LiveSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _latch_key(topic: str, data: bytes) -> str:
    """Which kept message a new one replaces: per child frame on /tf, one per topic elsewhere."""
    if topic != topics.TF:
        return ""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    try:
        return FrameTransform.FromString(data).child_frame_id
    except Exception:  # noqa: BLE001 - a message we cannot parse is simply not kept apart
        return ""


def _listener(foxglove: Any, sink: LiveSink) -> Any:
    """The SDK's server listener: a new subscription gets the kept state messages of its topic."""

    class Listener(foxglove.ServerListener):  # type: ignore[misc, name-defined]
        def on_subscribe(self, client: Any, channel: Any) -> None:
            sink.subscriptions += 1
            topic = getattr(channel, "topic", None)
            if topic in LATCHED:
                threading.Thread(target=sink._resend, args=(topic,), name="nbs-live-resend", daemon=True).start()

    return Listener()


__all__ = ["DEFAULT_PORT", "LiveSink", "check_port_free", "import_foxglove"]
