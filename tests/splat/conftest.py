"""Shared scenes and comparison helpers for the rasterizer tests (fixtures return plain functions)."""

from __future__ import annotations

import math

import pytest
import torch

from nbs_edge.geometry import look_at
from nbs_edge.splat.types import RasterCamera


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    """Per-tensor relative error max|a - b| / max|b| (0 when both are zero).

    This is the metric of the 1e-5 exactness requirement: it is scale-free per tensor and does not
    blow up on individual entries that are ~0 (most gradient entries of a sparse render are).
    """
    a, b = a.detach().double(), b.detach().double()
    scale = float(b.abs().max()) if b.numel() else 0.0
    diff = float((a - b).abs().max()) if b.numel() else 0.0
    if scale == 0.0:
        return diff
    return diff / scale


def make_camera(width: int = 48, height: int = 40, fx: float | None = None, fy: float | None = None,
                cx: float | None = None, cy: float | None = None, dtype: torch.dtype = torch.float32,
                eye=(0.3, -0.2, -2.8), target=(0.0, 0.0, 0.0)) -> RasterCamera:
    """An OpenCV camera looking at the origin from ``eye`` (rotated, translated: a non-trivial viewmat)."""
    fx = fx if fx is not None else 1.1 * width
    fy = fy if fy is not None else 1.05 * width
    cx = cx if cx is not None else 0.47 * width
    cy = cy if cy is not None else 0.53 * height
    T_world_cam = torch.as_tensor(look_at(eye, target, (0.0, -1.0, 0.0)), dtype=torch.float64)
    viewmat = torch.linalg.inv(T_world_cam).to(dtype)
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)
    return RasterCamera(viewmat=viewmat, K=K, width=width, height=height)


def random_scene(n: int = 200, seed: int = 0, spread: float = 0.6, scale: float = 0.05,
                 opacity: tuple[float, float] = (0.05, 0.95), channels: int = 3,
                 dtype: torch.dtype = torch.float32) -> list[torch.Tensor]:
    """[means, quats, scales, opacities, colors] of n random Gaussians around the origin."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) * 2 - 1) * spread
    quats = torch.randn(n, 4, generator=g)
    scales = scale * torch.exp(0.5 * torch.randn(n, 3, generator=g))
    lo, hi = opacity
    opacities = lo + (hi - lo) * torch.rand(n, generator=g)
    colors = torch.rand(n, channels, generator=g) * 2 - 0.5
    return [t.to(dtype) for t in (means, quats, scales, opacities, colors)]


def edge_case_scene(channels: int = 3, seed: int = 1) -> tuple[list[torch.Tensor], RasterCamera]:
    """Behind the camera, partly off-screen, extremely thin, a pixel under hundreds, empty tiles, beyond far.

    Camera at z = -3 looking along +z (image x = world x, image y = world y), 112 x 40 px: the scene
    spans about +-20 px around the centre, so the left tiles stay empty; a group straddles the right border.
    """
    cam = make_camera(width=112, height=40, fx=105.0, fy=100.0, cx=63.0, cy=21.0, eye=(0.0, 0.0, -3.0))
    cam.far = 6.0
    parts = [random_scene(120, seed=seed, spread=0.5, channels=channels)]
    behind = random_scene(20, seed=seed + 1, spread=0.4, channels=channels)
    behind[0][:, 2] = -3.5 - behind[0][:, 2].abs()  # behind the camera centre
    parts.append(behind)
    offscreen = random_scene(20, seed=seed + 2, spread=0.2, scale=0.15, channels=channels)
    offscreen[0][:, 0] += 1.4  # straddling the right image border (x ~ 63 + 49 px)
    parts.append(offscreen)
    thin = random_scene(30, seed=seed + 3, spread=0.5, channels=channels)
    thin[2][:, 0] = 1e-6  # extremely thin along one axis
    thin[2][:10, 1] = 1e-6  # and some needle-like
    parts.append(thin)
    pile = random_scene(300, seed=seed + 4, spread=0.02, scale=0.06, opacity=(0.01, 0.05), channels=channels)
    parts.append(pile)  # hundreds over the centre pixel, low opacity: no early stop there
    far = random_scene(10, seed=seed + 5, spread=0.3, channels=channels)
    far[0][:, 2] += 4.0  # beyond cam.far (camera-frame z > 6)
    parts.append(far)
    params = [torch.cat([p[i] for p in parts]) for i in range(5)]
    return params, cam


def dense_scene(n: int, width: int, height: int, seed: int = 0) -> tuple[list[torch.Tensor], RasterCamera]:
    """Many overlapping Gaussians (tens per pixel, triggers the early stop)."""
    g = torch.Generator().manual_seed(seed)
    f = float(width)
    z = 2.5 + torch.rand(n, generator=g)
    x = (torch.rand(n, generator=g) * 2 - 1) * 0.5 * width / f * z
    y = (torch.rand(n, generator=g) * 2 - 1) * 0.5 * height / f * z
    means = torch.stack((x, y, z), -1)
    sigma_px = math.sqrt(30.0 * width * height / (4 * math.pi * n))
    scales = (sigma_px * z[:, None] / f) * torch.exp(0.4 * torch.randn(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    opacities = 0.1 + 0.8 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return [means, quats, scales, opacities, colors], RasterCamera(torch.eye(4), K, width, height)


@pytest.fixture
def rel_err():
    return relative_error


@pytest.fixture
def camera_factory():
    return make_camera


@pytest.fixture
def scene_factory():
    return random_scene


@pytest.fixture
def edge_scene():
    return edge_case_scene


@pytest.fixture
def dense_scene_factory():
    return dense_scene
