"""Behaviour: with one side of the object never seen, fisher-depth ranks views of that side first.

Scene: an opaque ball of 500 Gaussians (radius 6 cm) at the default object centre; training views
and candidates come from the planner's sphere sampler (radius 0.3-0.5 m, polar 30-60 deg). Training
views look from azimuth -50..50 deg; candidates from the seen arc (-40..40) and the far arc (140..220).
Measured: the lowest unseen-side score is 4.5e5 x the highest seen-side score; the test asks for 1e3 x.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from nbs_edge.config import FisherConfig, PlanningConfig
from nbs_edge.fisher.params import GEOMETRY_WIDTH, GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.fisher.selection import SelectionContext, make_strategy
from nbs_edge.geometry import inverse
from nbs_edge.planning.candidates import sample_camera_poses
from nbs_edge.splat.types import RasterCamera

CENTRE = np.array([0.5, 0.0, 0.06])
MARGIN = 1e3


def _ball(n: int = 500, radius: float = 0.06) -> GaussianParams:
    g = torch.Generator().manual_seed(0)
    d = torch.randn(n, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    means = torch.tensor(CENTRE) + radius * d
    scales = torch.full((n, 3), 0.012, dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64).repeat(n, 1)
    return GaussianParams(means, quats, scales, torch.full((n,), 0.9, dtype=torch.float64),
                          torch.rand(n, 3, generator=g, dtype=torch.float64))


def _cameras(azimuth_deg: tuple[float, float], n: int, seed: int) -> list[RasterCamera]:
    cfg = PlanningConfig(polar_max_deg=60, azimuth_min_deg=azimuth_deg[0], azimuth_max_deg=azimuth_deg[1])
    poses = [T for T in sample_camera_poses(CENTRE, cfg, 4 * n, np.random.default_rng(seed))
             if math.degrees(math.acos((T[2, 3] - CENTRE[2]) / np.linalg.norm(T[:3, 3] - CENTRE))) > 30][:n]
    K = torch.tensor([[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]], dtype=torch.float64)
    return [RasterCamera(viewmat=torch.tensor(inverse(T)), K=K, width=32, height=32) for T in poses]


def test_fisher_depth_prefers_the_unseen_side():
    params = _ball()
    strategy = make_strategy(FisherConfig(strategy="fisher-depth", method="exact"))
    h_train = HTrain(params.num_gaussians, GEOMETRY_WIDTH + 3)
    for cam in _cameras((-50, 50), 4, seed=1):
        h_train.add(strategy.hessian(params, cam))
    seen, unseen = _cameras((-40, 40), 4, seed=2), _cameras((140, 220), 4, seed=3)
    sel = strategy.select(seen + unseen, SelectionContext(params=params, h_train=h_train))
    assert sel.n_scored == 8
    s = np.array(sel.scores)
    assert s[4:].min() > MARGIN * s[:4].max(), s
    assert set(sel.ranked()[:4]) == {4, 5, 6, 7}
