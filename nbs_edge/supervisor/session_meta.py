"""The ``session`` metadata record of a run's MCAP: what made it, where and when (no secret in it)."""

from __future__ import annotations

import datetime as dt
import functools
import platform
import socket
import subprocess
from pathlib import Path

import nbs_edge
from nbs_edge.config import NbsConfig, config_to_toml


@functools.cache
def git_commit() -> str | None:
    """HEAD of the git checkout the package runs from (None for an installed wheel or sdist)."""
    root = Path(nbs_edge.__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    if out.returncode != 0 or not commit:
        return None
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5, check=False).stdout.strip()
    return commit + ("-dirty" if dirty else "")


def session_metadata(cfg: NbsConfig, started: dt.datetime | None = None, resumed: bool = False) -> dict[str, str]:
    """nbs-edge version, git commit (if known), host, start time (UTC, ISO 8601), scene and the effective
    config as TOML with secrets masked."""
    started = started or dt.datetime.now(dt.UTC)
    return {
        "kind": "nbs_session",
        "nbs_edge_version": nbs_edge.__version__,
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
