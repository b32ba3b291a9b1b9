"""Fixtures: small synthetic sessions in tmp dirs."""

from __future__ import annotations

import pytest

from tests.recording.session_builder import Session, build_session


@pytest.fixture
def session(tmp_path) -> Session:
    return build_session(tmp_path / "session.mcap")
