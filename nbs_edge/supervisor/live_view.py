"""The live view of a run (``nbs-edge run --live``): the Foxglove WebSocket server that the session
writer streams to, and the browser splat viewer; both started before the run, so a missing extra or a
port in use stops it before anything moves."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from nbs_edge.config import LiveConfig
from nbs_edge.recording.live import LiveSink, import_foxglove
from nbs_edge.recording.splat_viewer import SplatViewer, import_viser

log = logging.getLogger("nbs_edge.supervisor")


@dataclass
class LiveView:
    sink: LiveSink
    viewer: SplatViewer | None
    _closed: bool = field(default=False, init=False)

    @classmethod
    def start(cls, cfg: LiveConfig) -> LiveView:
        """Both servers (MissingExtraError naming ``nbs-edge[live]``, ConfigError for a port in use)."""
        import_foxglove()
        if cfg.viewer:
            import_viser()  # both extras checked before either server starts
        sink = LiveSink(cfg.host, cfg.port, queue_messages=cfg.queue_messages, client_backlog=cfg.client_backlog)
        try:
            viewer = SplatViewer(cfg.host, cfg.viewer_port) if cfg.viewer else None
        except BaseException:
            sink.close()
            raise
        log.info("live view: Foxglove ws://%s:%d%s", cfg.host, sink.port,
                 f", browser viewer {viewer.url}" if viewer else "")
        return cls(sink, viewer)

    def describe(self) -> str:
        parts = [f"Foxglove: open connection ws://{self.sink.host}:{self.sink.port}"]
        if self.viewer is not None:
            parts.append(f"browser viewer: {self.viewer.url}")
        return "; ".join(parts)

    def close(self) -> None:
        """Stop both servers (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.sink.close()
        finally:
            if self.viewer is not None:
                self.viewer.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
