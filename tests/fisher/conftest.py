"""Tiny float64 scenes for Hessian tests (brute force must stay cheap: 16x16 px, <= 40 Gaussians)."""

from __future__ import annotations

import math

import pytest
import torch

from nbs_edge.fisher.params import GaussianParams
from nbs_edge.geometry import inverse, look_at
from nbs_edge.splat.types import RasterCamera
from tests.torch_threads import one_thread


def make_params(n: int = 30, seed: int = 0, dtype: torch.dtype = torch.float64, spread: float = 0.6,
                centre=(0.0, 0.0, 2.5), size: float = 0.08) -> GaussianParams:
    g = torch.Generator().manual_seed(seed)
    c = torch.tensor(centre, dtype=dtype)
    means = c + (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([2 * spread, 2 * spread, 1.0],
                                                                                     dtype=dtype)
    scales = size * torch.exp(0.3 * torch.randn(n, 3, generator=g, dtype=dtype))
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    opac = 0.2 + 0.7 * torch.rand(n, generator=g, dtype=dtype)
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return GaussianParams(means, quats, scales, opac, colors)


def camera_looking_at(eye, target=(0.0, 0.0, 2.5), size: int = 16, focal: float = 20.0,
                      dtype: torch.dtype = torch.float64) -> RasterCamera:
    T_world_cam = look_at(eye, target, up=(0.0, -1.0, 0.0))
    K = torch.tensor([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1]], dtype=dtype)
    return RasterCamera(viewmat=torch.tensor(inverse(T_world_cam), dtype=dtype), K=K, width=size, height=size)


def orbit_cameras(n: int, radius: float = 2.5, target=(0.0, 0.0, 2.5), size: int = 16, focal: float = 20.0,
                  start: float = 0.0, span: float = 2 * math.pi) -> list[RasterCamera]:
    cams = []
    for k in range(n):
        a = start + span * k / n
        eye = (target[0] + radius * math.sin(a), target[1] - 0.3, target[2] - radius * math.cos(a))
        cams.append(camera_looking_at(eye, target, size, focal))
    return cams


def tiny_scene() -> tuple[GaussianParams, RasterCamera]:
    """30 Gaussians seen by a 16x16 camera at the origin."""
    return make_params(30), RasterCamera(viewmat=torch.eye(4, dtype=torch.float64),
                                         K=torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]], dtype=torch.float64),
                                         width=16, height=16)


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """Tiny tensors: intra-op threads only add contention on the shared 2-core machine (10x slower)."""
    with one_thread():
        yield


@pytest.fixture
def tiny() -> tuple[GaussianParams, RasterCamera]:
    return tiny_scene()
