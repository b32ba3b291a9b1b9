"""Fixtures: a small posed capture recorded to a tmp MCAP."""

from __future__ import annotations

import pytest

from tests.recording.session_builder import Session, build_session


@pytest.fixture
def capture(tmp_path) -> Session:
    """6 views, 100 ms apart: arm state + posed RGB-D frame + tactile frame + event at each."""
    return build_session(tmp_path / "capture.mcap")
