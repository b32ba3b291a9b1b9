"""One trial of the next-best-view benchmark: a posed sim capture split into initial views, a
candidate pool and held-out views, with the priors of every captured view computed once.

Everything here is shared by all methods of a seed: the same initial views, the same pool (with
the same priors per view), the same held-out views and the same initial Gaussians.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nbs_edge.config import NbsConfig, parse_config
from nbs_edge.errors import DataError
from nbs_edge.priors.pipeline import PriorPipeline
from nbs_edge.sims.capture import plan_capture
from nbs_edge.sims.truth import SimTruth
from nbs_edge.sims.world import SimView, SimWorld
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.views import process_frame, training_view


@dataclass(frozen=True)
class Sizes:
    """How big one trial is: image, capture, schedule."""

    width: int = 96
    height: int = 72
    capture_views: int = 40  # posed views captured; initial views are drawn from them, the rest is the pool
    eval_views: int = 34  # held-out views (the paper's 34), exact renders never trained on
    initial_views: int = 6
    candidates: int = 10  # candidates offered per selection (drawn from the untaken pool)
    views_to_add: int = 4
    select_every: int = 120
    steps: int = 600
    max_gaussians: int = 3000  # densification cap: bounds the cost of the exact Hessians

    def selection_steps(self) -> list[int]:
        return [self.select_every * (k + 1) for k in range(self.views_to_add)]


@dataclass
class Trial:
    """Initial views, candidate pool, held-out views and the initial model of one (scene, seed)."""

    scene: str
    seed: int
    cfg: NbsConfig
    initial: list[TrainingView]
    pool: list[TrainingView]  # candidate pool, fixed order
    heldout: list[TrainingView]
    init_tensors: dict[str, torch.Tensor]
    sizes: Sizes

    def initial_model(self) -> Gaussians:
        """A fresh copy of the lifted initial Gaussians (as the supervisor builds them)."""
        t = {k: v.clone() for k, v in self.init_tensors.items()}
        extras = torch.where(t["is_object"], 2.0, -2.0).reshape(-1, 1).float()
        return Gaussians.create(t["means"], t["scales"], t["quats"], t["opacities"], t["colors"], extras,
                                sh_degree=self.cfg.splat.sh_degree, extra_channels=1)

    def candidates(self, round_index: int, taken: set[int]) -> list[int]:
        """Pool indices offered at selection ``round_index``: the first ``sizes.candidates`` untaken ones
        of a permutation fixed by (seed, round), so every method sees the same offer given the same taken set."""
        order = np.random.default_rng([self.seed, round_index, 0xCA4D]).permutation(len(self.pool))
        return [int(i) for i in order if int(i) not in taken][: self.sizes.candidates]


def bench_config(scene: str, sizes: Sizes, method: str = "auto", seed: int = 0, sims: str = "v2") -> NbsConfig:
    """The config of the benchmark: scene of ``seed``, sim sensor and prior models ``sims`` ("v1" = the earlier
    ones), no camera optimisation, no reported-pose noise."""
    return parse_config({
        "scene": {"name": scene, "seed": seed},
        "camera": {"type": "sim", "width": sizes.width, "height": sizes.height},
        "sim": {"sensor": {"pose_noise_trans_m": 0.0, "pose_noise_rot_deg": 0.0, "model": sims},
                "mono": {"model": sims}, "masks": {"model": sims}},
        "priors": {"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}, "lifting": {"fraction": 0.02}},
        "splat": {"sh_degree": 1, "sh_increase_every": max(1, sizes.steps // 3)},
        "train": {"steps": sizes.steps, "camera_opt": {"enabled": False},
                  "densify": {"warmup_steps": max(50, sizes.select_every // 2), "every": max(25, sizes.steps // 24),
                              "stop_split_step": int(sizes.steps * 0.85),
                              "max_gaussians": sizes.max_gaussians}},
        "fisher": {"method": method},
        "planning": {"candidates": sizes.candidates},
        "supervisor": {"initial_views": sizes.initial_views, "select_every": sizes.select_every,
                       "views_to_add": sizes.views_to_add},
    })


class _CaptureCamera:
    """What SimTruth reads from a sim camera: the ground truth of frame ``seq``."""

    def __init__(self) -> None:
        self.views: dict[int, SimView] = {}

    def ground_truth(self, seq: int) -> SimView:
        return self.views[seq]


def split_capture(n_capture: int, n_initial: int, seed: int) -> tuple[list[int], list[int]]:
    """(initial, pool) capture indices: ``n_initial`` drawn at random by ``seed``, the rest is the pool."""
    if n_initial >= n_capture:
        raise DataError(f"nbv: need more captured views ({n_capture}) than initial views ({n_initial})")
    order = np.random.default_rng([seed, 0x1417]).permutation(n_capture)
    return sorted(int(i) for i in order[:n_initial]), sorted(int(i) for i in order[n_initial:])


def build_trial(scene: str, seed: int, sizes: Sizes, method: str = "auto", sims: str = "v2") -> Trial:
    """Capture (plan_capture poses, sim sensors), priors of every view, held-out renders, lifted init."""
    cfg = bench_config(scene, sizes, method, seed, sims)
    world = SimWorld(cfg)
    plan = plan_capture(cfg, sizes.capture_views, sizes.eval_views, seed)
    cam = _CaptureCamera()
    truth = SimTruth(cfg, world, cam)
    models = truth.prior_models()
    pipeline = PriorPipeline.from_config(cfg.priors, models.mono_depth, models.masks, models.object_masker,
                                         (cfg.camera.depth_noise_base_m, cfg.camera.depth_noise_quadratic))
    initial_idx, pool_idx = split_capture(sizes.capture_views, sizes.initial_views, seed)
    # a capture index is also the frame seq: noise and prior-sim seeds follow it, as in a real capture
    sim_views = {i: world.camera_view(i, plan.T_base_camera[i], cfg.camera.id) for i in initial_idx + pool_idx}
    cam.views = {i: v for i, v in sim_views.items()}
    prior_pairs: list[Any] = []
    views: dict[int, TrainingView] = {}
    for n, i in enumerate(initial_idx + pool_idx):  # initial views first: the first one starts the object track
        frame = sim_views[i].frame
        pv, priors = process_frame(pipeline, frame, i, truth, first=n == 0)
        views[i] = training_view(frame, priors, f"view-{i:03d}")
        if i in initial_idx:
            prior_pairs.append((pv, priors))
    lifted = pipeline.lift([p[0] for p in prior_pairs], [p[1] for p in prior_pairs], seed=seed)
    heldout = []
    for j, T in enumerate(plan.T_eval):
        r = world.render_truth(T)
        heldout.append(TrainingView(r.color_f.copy(), world.camera, T, depth=r.depth.copy(),
                                    object_mask=r.object_mask.astype(np.float32), name=f"heldout-{j}"))
    return Trial(scene, seed, cfg, [views[i] for i in initial_idx], [views[i] for i in pool_idx], heldout,
                 lifted.as_tensors(), sizes)

