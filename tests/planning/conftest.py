"""Shared fixtures for planning tests: one kinematics model per session (URDF parsing is not free)."""

from __future__ import annotations

import pytest

from nbs_edge.planning.kinematics import Gen3Kinematics


@pytest.fixture(scope="session")
def kin() -> Gen3Kinematics:
    return Gen3Kinematics()
