"""Small synthetic scenes for the training-side splat tests (model, densify, trainer).

Tests run torch on one thread: on the shared 2-core machine, OpenMP workers that spin between
parallel regions slow these tiny problems down by an order of magnitude.
"""

from __future__ import annotations

import pytest
import torch

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.geometry import PinholeCamera
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import orbit_poses, render_views
from tests.torch_threads import one_thread


def random_gaussians(n: int, seed: int = 0, spread: float = 0.5, scale: float = 0.04, opacity: float = 0.8,
                     sh_degree: int = 3) -> Gaussians:
    """``n`` random Gaussians in a cube of side ``spread`` at the origin; the extra channel marks x > 0."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * spread
    scales = scale * (0.5 + torch.rand(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    extras = torch.where(means[:, :1] > 0, 5.0, -5.0)
    return Gaussians.create(means, scales, quats, opacity, torch.rand(n, 3, generator=g), extras,
                            sh_degree=sh_degree)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Autouse in every module that imports it: each test runs with one torch thread."""
    with one_thread():
        yield


def scene(n: int = 300, size: int = 32, views: int = 5, seed: int = 0, backend: str = "reference"):
    """(ground-truth model, views rendered from it on an orbit) for a size x size pinhole camera."""
    gt = random_gaussians(n, seed)
    cam = PinholeCamera.from_fov(size, size, 60)
    with one_thread():
        return gt, render_views(gt, cam, orbit_poses(views, 1.2, 0.5), backend=backend)


def perturbed_init(gt: Gaussians, seed: int = 1, noise: float = 0.05) -> Gaussians:
    """A worse starting model: means jittered, grey colours, low opacity, same size."""
    g = torch.Generator().manual_seed(seed)
    means = gt.means.detach() + noise * torch.randn(gt.num_gaussians, 3, generator=g)
    return Gaussians.create(means, gt.scales.detach() * 0.8, opacities=0.1, sh_degree=gt.sh_degree)


def fast_config(steps: int = 100, warmup: int = 10, every: int = 10) -> tuple[TrainConfig, SplatConfig]:
    """A config with every loss term on and an early densification schedule."""
    cfg = TrainConfig(steps=steps)
    cfg.densify.warmup_steps = warmup
    cfg.densify.every = every
    cfg.densify.reset_every = 3
    cfg.losses.depth_tv = 0.1
    cfg.losses.flatten = 0.01
    cfg.losses.scale_reg_every = 3
    cfg.lr.camera = 1e-3
    return cfg, SplatConfig(sh_degree=2, sh_increase_every=10, random_background=True, torch_threads=1)
