"""The free-space regulariser against a per-Gaussian loop over pixels (PinholeCamera.project), and in the trainer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from splat_train_utils import one_torch_thread  # noqa: F401 (autouse fixture)

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.geometry import PinholeCamera, inverse, look_at, transform_points
from nbs_edge.splat import floaters
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView

CAM = PinholeCamera.from_fov(24, 18, 60.0)


def _view(T: np.ndarray, depth: np.ndarray, conf: np.ndarray | None, name: str = "v") -> TrainingView:
    return TrainingView(np.full((CAM.height, CAM.width, 3), 0.5, np.float32), CAM, T, depth=depth,
                        depth_confidence=conf, name=name)


def _brute_force(means: np.ndarray, views: list[TrainingView], margin: float, radius: int) -> np.ndarray:
    out = np.zeros(len(means), bool)
    for v in views:
        if v.depth_confidence is None:
            continue
        d, c = v.depth.numpy(), v.depth_confidence.numpy()
        pc = transform_points(inverse(v.T_world_camera), means)
        for i, p in enumerate(pc):
            if p[2] <= 1e-3:
                continue
            uv, _ = CAM.project(p[None])
            u, w = int(np.floor(uv[0, 0])), int(np.floor(uv[0, 1]))
            if not (0 <= u < CAM.width and 0 <= w < CAM.height):
                continue
            window = [(y, x) for y in range(w - radius, w + radius + 1) for x in range(u - radius, u + radius + 1)
                      if 0 <= y < CAM.height and 0 <= x < CAM.width]
            if all(c[y, x] > 0.5 and d[y, x] > 0 for y, x in window):
                surface = min(d[y, x] for y, x in window)
                out[i] |= p[2] < surface - margin
    return out


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_free_space_mask_matches_a_per_pixel_loop(radius):
    rng = np.random.default_rng(3)
    views = []
    for k in range(3):
        T = look_at(np.array([np.cos(2 * k), np.sin(2 * k), 0.4]), np.zeros(3))
        depth = rng.uniform(0.6, 1.4, (CAM.height, CAM.width)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.02] = 0.0  # holes
        conf = (rng.random(depth.shape) > 0.04).astype(np.float32)
        views.append(_view(T, depth, conf if k < 2 else None, f"v{k}"))  # the third takes no part
    means = rng.uniform(-0.5, 0.5, (1500, 3))
    got = floaters.free_space_mask(torch.tensor(means, dtype=torch.float32), views, 0.05, radius).numpy()
    want = _brute_force(means, views, 0.05, radius)
    assert got.sum() > 10 and (~got).sum() > 10  # both kinds present
    assert np.array_equal(got, want)


def test_silhouette_neighbours_of_a_non_confident_pixel_are_not_floaters():
    T = look_at(np.array([0.0, -1.0, 0.0]), np.zeros(3))
    depth = np.full((CAM.height, CAM.width), 2.0, np.float32)
    conf = np.ones_like(depth)
    conf[9, 12] = 0.0  # one pixel without evidence (a flying pixel at a silhouette)
    view = _view(T, depth, conf)
    uv_centre = transform_points(T, np.array([[(12.5 - CAM.cx) / CAM.fx, (9.5 - CAM.cy) / CAM.fy, 1.0]]))
    uv_next = transform_points(T, np.array([[(13.5 - CAM.cx) / CAM.fx, (9.5 - CAM.cy) / CAM.fy, 1.0]]))
    far = transform_points(T, np.array([[(3.5 - CAM.cx) / CAM.fx, (3.5 - CAM.cy) / CAM.fy, 1.0]]))
    m = torch.tensor(np.concatenate([uv_centre, uv_next, far]), dtype=torch.float32)  # all at z = 1 m, 1 m in front
    assert floaters.free_space_mask(m, [view], 0.01, 1).tolist() == [False, False, True]
    assert floaters.free_space_mask(m, [view], 0.01, 0).tolist() == [False, True, True]


def test_decay_multiplies_the_opacity_of_the_masked_gaussians():
    logits = torch.logit(torch.tensor([0.9, 0.5, 0.2, 0.7]))
    before = torch.sigmoid(logits).clone()
    n = floaters.decay_opacities(logits, torch.tensor([True, False, True, False]), 0.1)
    assert n == 2
    after = torch.sigmoid(logits)
    assert torch.allclose(after, before * torch.tensor([0.9, 1.0, 0.9, 1.0]), atol=1e-6)


def test_trainer_decays_a_floater_in_front_of_a_confident_wall():
    """A wall seen by two views with confident depth, one Gaussian 0.5 m in front of it: only that one fades."""
    poses = [look_at(np.array([x, -1.0, 0.0]), np.array([x, 0.0, 0.0])) for x in (-0.05, 0.05)]
    xs, zs = np.meshgrid(np.linspace(-0.8, 0.8, 40), np.linspace(-0.6, 0.6, 30))
    wall = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1)
    means = np.concatenate([wall, [[0.0, -0.5, 0.0]]])
    n = len(means)
    model = Gaussians.create(torch.tensor(means, dtype=torch.float32), torch.full((n, 3), 0.03), opacities=0.8,
                             sh_degree=0)
    views = [_view(T, np.full((CAM.height, CAM.width), 1.0, np.float32), np.ones((CAM.height, CAM.width),
                                                                                   np.float32), f"w{i}")
             for i, T in enumerate(poses)]
    cfg = TrainConfig(steps=5)
    cfg.losses.depth_mode = "none"
    cfg.losses.floater_decay = 0.2
    cfg.densify.enabled = False
    cfg.lr.opacities = 1e-8  # the regulariser alone moves the opacities
    trainer = Trainer(model, views, cfg, SplatConfig(sh_degree=0), backend="reference")
    results = trainer.train(5)
    assert [r.floaters for r in results] == [1] * 5
    op = trainer.model.opacities.detach()
    assert float(op[-1]) == pytest.approx(0.8 * 0.8**5, rel=1e-3)
    assert torch.allclose(op[:-1], torch.full((n - 1,), 0.8), atol=1e-4)
