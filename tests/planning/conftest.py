"""Shared fixtures for planning tests: one kinematics model per session (URDF parsing is not free)."""

from __future__ import annotations

import pytest

from nbs_edge.planning.kinematics import Gen3Kinematics
from tests.torch_threads import one_thread


@pytest.fixture(scope="session")
def kin() -> Gen3Kinematics:
    return Gen3Kinematics()


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """Small batched tensors: intra-op threads only add contention on the shared 2-core machine."""
    with one_thread():
        yield
