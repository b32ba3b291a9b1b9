"""MCAP replay twins in the HAL contract suites (a small synthetic capture in a temp dir)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import cache
from pathlib import Path

from nbs_edge.sims.replay import McapReplayArm, McapReplayCamera, McapReplayTactile
from tests.recording.session_builder import build_session


@cache
def _capture() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="nbs-replay-contract-"))
    atexit.register(shutil.rmtree, folder, True)
    return build_session(folder / "capture.mcap", n_views=6, period_ns=20_000_000).path


CAMERAS = [
    ("mcap_replay_fast", lambda: McapReplayCamera.open(_capture(), as_fast_as_possible=True)),
    ("mcap_replay_paced", lambda: McapReplayCamera.open(_capture(), speed=1.0)),
]
TACTILES = [
    ("mcap_replay_fast", lambda: McapReplayTactile.open(_capture(), as_fast_as_possible=True)),
    ("mcap_replay_paced", lambda: McapReplayTactile.open(_capture(), speed=2.0)),
]
ARMS = [
    ("mcap_replay_fast", lambda: McapReplayArm.open(_capture(), as_fast_as_possible=True)),
    ("mcap_replay_paced", lambda: McapReplayArm.open(_capture(), speed=1.0, move_speed_m_s=5.0)),
]
COVERS = {"camera": {"mcap_replay"}, "tactile": {"mcap_replay"}, "arm": {"mcap_replay"}}  # the registry backends (kind -> types) these entries implement
