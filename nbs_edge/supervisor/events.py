"""Runtime events (budget overruns, stage failures, selections) logged and forwarded to the session recording."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

log = logging.getLogger("nbs_edge.supervisor")

EventSink = Callable[[str, dict[str, Any], int], None]  # (topic, payload, t_host_ns)


@dataclass(frozen=True)
class Event:
    """One thing that happened: ``kind`` in {overrun, failure, retry, fallback, selection, view_added, ...}."""

    kind: str
    stage: str
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)
    t_host_ns: int = field(default_factory=time.monotonic_ns)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class EventLog:
    """Thread-safe event list with optional sinks (the session MCAP's ``/events`` channel, tests)."""

    def __init__(self) -> None:
        self._events: list[Event] = []
        self._sinks: list[EventSink] = []
        self._lock = threading.Lock()

    def add_sink(self, sink: EventSink, replay: bool = True) -> None:
        """Forward every later event to ``sink``; with ``replay``, the events emitted so far first."""
        with self._lock:
            earlier = list(self._events) if replay else []
            self._sinks.append(sink)
        for event in earlier:
            try:
                sink("/events", event.to_json(), event.t_host_ns)
            except Exception:  # noqa: BLE001
                log.exception("event sink failed for %s", event.kind)

    def emit(self, event: Event, topic: str = "/events") -> Event:
        with self._lock:
            self._events.append(event)
        level = logging.WARNING if event.kind in ("overrun", "failure", "fallback") else logging.INFO
        log.log(level, "[%s] %s: %s %s", event.stage, event.kind, event.message, event.data or "")
        for sink in self._sinks:
            try:
                sink(topic, event.to_json(), event.t_host_ns)
            except Exception:  # noqa: BLE001 - a broken sink must not kill the run; it is logged
                log.exception("event sink failed for %s", event.kind)
        return event

    def of_kind(self, kind: str, stage: str | None = None) -> list[Event]:
        with self._lock:
            return [e for e in self._events if e.kind == kind and (stage is None or e.stage == stage)]

    def all(self) -> list[Event]:
        with self._lock:
            return list(self._events)
