"""The ``session`` metadata record of a run's MCAP: what made it, where and when (no secret in it)."""

from __future__ import annotations

import datetime as dt
import platform
import socket

from nbs_edge.about import VERSION, git_commit
from nbs_edge.config import NbsConfig, config_to_toml


def session_metadata(cfg: NbsConfig, started: dt.datetime | None = None, resumed: bool = False) -> dict[str, str]:
    """nbs-edge version, git commit (if known), host, start time (UTC, ISO 8601), scene and the effective
    config as TOML with secrets masked."""
    started = started or dt.datetime.now(dt.UTC)
    return {
        "kind": "nbs_session",
        "nbs_edge_version": VERSION,
        "git_commit": git_commit() or "unknown",
        "host": socket.gethostname(),
        "platform": f"{platform.system()} {platform.release()} {platform.machine()}",
        "python": platform.python_version(),
        "start_time": started.isoformat(timespec="seconds"),
        "scene": cfg.scene.name,
        "resumed": str(resumed).lower(),
        "devices": ", ".join(f"{k}={getattr(cfg, k).type}" for k in ("camera", "arm", "tactile", "safety")),
        "config": config_to_toml(cfg, secrets=True),  # SecretStr fields print as **********
    }
