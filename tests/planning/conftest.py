"""Shared fixtures for planning tests: one kinematics model per session (URDF parsing is not free)."""

from __future__ import annotations

import pytest

from nbs_edge.planning.kinematics import Gen3Kinematics


@pytest.fixture(scope="session")
def kin() -> Gen3Kinematics:
    return Gen3Kinematics()


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """Small batched tensors: intra-op threads only add contention on the shared 2-core machine."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
