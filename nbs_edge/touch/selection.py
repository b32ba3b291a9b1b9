"""Touch selection: depth-only FisherRF through a touch camera on the object's Gaussians, random, or none.

``fisher-touch`` scores each candidate by the FisherRF gain of its touch camera with colour weight 0
and depth weight 1, H_cand masked to object Gaussians (``fisher.scoring.apply_mask``):

    score = sum_{i, theta} mask_i H_depth[i, theta] / (H_train_depth[i, theta] + lambda)

The scoring camera starts where the training touch camera sits (``camera_offset_m`` behind the gel
centre at contact) and is pulled back along its -z in ``pullback_step_m`` steps until more than
``pullback_min_coverage`` of its image has alpha > 0.5 (the paper's "until a surface of non-zero
depth can be rendered"); a candidate that never does is recorded as unscored. Its far plane sits
``camera_far_margin_m`` past the expected surface: a touch learns nothing about what lies behind it.

Only Gaussians the camera sees (non-zero screen radius) get a Hessian, and with a single zero colour
channel: depth does not depend on colour, and an unseen Gaussian's rows are zero, so the scores equal
those of ``fisher.selection.FisherStrategy`` on the whole model with depth-only weights (a test
checks it), at a fraction of the cost. Anytime like views: scoring stops once ``budget_s`` is spent
(at least one candidate is scored) and the best scored so far is returned.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from nbs_edge.config import FisherConfig, TouchConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian
from nbs_edge.fisher.params import GEOMETRY_WIDTH, GaussianParams
from nbs_edge.fisher.scoring import HTrain, ScoreWeights, apply_mask, score_matrices
from nbs_edge.fisher.selection import FisherStrategy, Selection
from nbs_edge.geometry import inverse
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.types import RasterCamera
from nbs_edge.touch.camera import T_sensor_touch_camera, touch_camera
from nbs_edge.touch.candidates import TouchCandidate, object_probability

TOUCH_STRATEGIES = ("fisher-touch", "random-touch", "none")
DEPTH_ONLY = ScoreWeights(rgb=0.0, depth=1.0)


@dataclass
class TouchSelection(Selection):
    """A selection over touch candidates, with the scoring camera of each scored one."""

    cameras: list[RasterCamera | None] = field(default_factory=list)
    pullback_m: list[float] = field(default_factory=list)  # NaN where not scored


def scoring_camera(T_base_sensor: np.ndarray, cfg: TouchConfig, pullback_m: float = 0.0) -> RasterCamera:
    """The touch camera of a contact pose, pulled back ``pullback_m`` along -z, far plane past the surface."""
    cam = touch_camera(cfg)
    back = cfg.camera_offset_m + pullback_m
    T = np.asarray(T_base_sensor, dtype=np.float64) @ T_sensor_touch_camera(back)
    far = back + cfg.gel_radius_m + cfg.camera_far_margin_m
    return RasterCamera(viewmat=torch.from_numpy(inverse(T)).float(), K=torch.from_numpy(cam.K).float(),
                        width=cam.width, height=cam.height, far=far)


def depth_params(model: Gaussians) -> GaussianParams:
    """The model's activated geometry with one zero colour channel (depth Hessians need no colour)."""
    n = model.num_gaussians
    return GaussianParams(model.means, model.quats, model.scales, model.opacities, model.means.new_zeros(n, 1))


def _subset(params: GaussianParams, index: Tensor) -> GaussianParams:
    return GaussianParams(params.means[index], params.quats[index], params.scales[index], params.opacities[index],
                          params.colors[index])


def _empty(name: str, n: int, t0: float) -> TouchSelection:
    return TouchSelection(None, [], [math.nan] * n, 0, time.perf_counter() - t0, name, cameras=[None] * n,
                          pullback_m=[math.nan] * n)


class FisherTouchStrategy:
    """Depth-only FisherRF of touch cameras on object Gaussians (module docstring)."""

    name = "fisher-touch"

    def __init__(self, touch: TouchConfig, fisher: FisherConfig | None = None, seed: int | None = None) -> None:
        fisher = fisher or FisherConfig()
        self.cfg = touch
        self.lam, self.reduction = fisher.lambda_, fisher.reduction
        self._fisher = FisherStrategy(DEPTH_ONLY, fisher.lambda_, fisher.reduction, fisher.variant, fisher.method,
                                      fisher.hutchinson_probes, name=self.name, seed=seed)

    def hessian(self, params: GaussianParams, camera: RasterCamera) -> ViewHessian:
        """The Hessian diagonals of one camera (how H_train of the training views is built for these scores)."""
        return self._fisher.hessian(params, camera)

    def visible(self, params: GaussianParams, camera: RasterCamera) -> Tensor:
        """Rows [M] of the Gaussians the camera sees (non-zero screen radius). The projection culls by
        the mean's depth first, so only means between the near and far planes are projected."""
        with torch.no_grad():
            V = camera.viewmat.to(params.means.dtype)
            z = params.means @ V[2, :3] + V[2, 3]
            rows = torch.nonzero((z > camera.near) & (z < camera.far)).squeeze(1)
            sub = _subset(params, rows)
            proj = project_gaussians(sub.means, sub.quats, sub.scales, camera.viewmat, camera.K,
                                     camera.width, camera.height, camera.near, camera.far)
        return rows[proj.radii > 0]

    def pull_back(self, params: GaussianParams, T_base_sensor: np.ndarray) -> tuple[RasterCamera, float, Tensor]:
        """(scoring camera, pull-back distance, visible rows); DataError when no position renders depth."""
        steps = int(math.floor(self.cfg.pullback_max_m / self.cfg.pullback_step_m + 1e-9))
        best = 0.0
        for k in range(steps + 1):
            back = k * self.cfg.pullback_step_m
            cam = scoring_camera(T_base_sensor, self.cfg, back)
            rows = self.visible(params, cam)
            if len(rows):
                sub = _subset(params, rows)
                with torch.no_grad():
                    out = rasterize(sub.means, sub.quats, sub.scales, sub.opacities, sub.colors, cam)
                coverage = float((out.alpha > 0.5).float().mean())
                if coverage >= self.cfg.pullback_min_coverage:
                    return cam, back, rows
                best = max(best, coverage)
        raise DataError(f"touch camera renders no depth within {self.cfg.pullback_max_m} m of pull-back "
                        f"(best coverage {best:.3f} < {self.cfg.pullback_min_coverage})")

    def score_camera(self, params: GaussianParams, rows: Tensor, camera: RasterCamera, object_prob: Tensor,
                     h_train: HTrain | None) -> tuple[float, bool]:
        """(score, estimate) of one scoring camera seeing ``rows``."""
        h = self._fisher.hessian(_subset(params, rows), camera)
        H_cand = apply_mask(h.depth[:, :GEOMETRY_WIDTH], object_prob[rows])
        H_train = h.depth.new_zeros(H_cand.shape) if h_train is None else h_train.depth[rows, :GEOMETRY_WIDTH]
        return score_matrices(H_cand, H_train.to(H_cand.dtype), self.lam, self.reduction), h.estimate

    def select(self, candidates: Sequence[TouchCandidate], model: Gaussians, h_train: HTrain | None = None,
               budget_s: float | None = None) -> TouchSelection:
        t0 = time.perf_counter()
        n = len(candidates)
        if not n:
            return _empty(self.name, 0, t0)
        if h_train is not None and h_train.num_gaussians != model.num_gaussians:
            raise DataError(f"{self.name}: H_train has {h_train.num_gaussians} rows, the model {model.num_gaussians}; "
                            "remap H_train after densification")
        params = depth_params(model)
        object_prob = object_probability(model).to(params.means.dtype)
        out = _empty(self.name, n, t0)
        for i, cand in enumerate(candidates):
            if (out.n_scored or out.errors) and budget_s is not None and time.perf_counter() - t0 >= budget_s:
                break
            try:
                cam, back, rows = self.pull_back(params, cand.T_base_sensor)
                out.scores[i], estimate = self.score_camera(params, rows, cam, object_prob, h_train)
            except DataError as exc:
                out.errors[i] = str(exc)
                continue
            out.cameras[i], out.pullback_m[i] = cam, back
            out.n_scored += 1
            out.estimate = out.estimate or estimate
        ranked = out.ranked()
        out.best, out.chosen = (ranked[0], ranked[:1]) if ranked else (None, [])
        out.elapsed = time.perf_counter() - t0
        return out


class RandomTouchStrategy:
    """Uniformly random among the candidates (the baseline)."""

    name = "random-touch"

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def select(self, candidates: Sequence[TouchCandidate], model: Gaussians | None = None,
               h_train: HTrain | None = None, budget_s: float | None = None) -> TouchSelection:
        t0 = time.perf_counter()
        out = _empty(self.name, len(candidates), t0)
        if candidates:
            out.scores = self.rng.random(len(candidates)).tolist()
            out.n_scored = len(candidates)
            out.best = int(np.argmax(out.scores))
            out.chosen = [out.best]
        out.elapsed = time.perf_counter() - t0
        return out


class NoTouchStrategy:
    """No touches: every selection comes back empty."""

    name = "none"

    def select(self, candidates: Sequence[TouchCandidate], model: Gaussians | None = None,
               h_train: HTrain | None = None, budget_s: float | None = None) -> TouchSelection:
        return _empty(self.name, len(candidates), time.perf_counter())


TouchStrategy = FisherTouchStrategy | RandomTouchStrategy | NoTouchStrategy


def make_touch_strategy(touch: TouchConfig, fisher: FisherConfig | None = None, seed: int | None = None
                        ) -> TouchStrategy:
    """The configured ``touch.strategy``."""
    if touch.strategy == "fisher-touch":
        return FisherTouchStrategy(touch, fisher, seed)
    if touch.strategy == "random-touch":
        return RandomTouchStrategy(seed)
    if touch.strategy == "none":
        return NoTouchStrategy()
    raise DataError(f"touch: strategy must be one of {TOUCH_STRATEGIES}, got {touch.strategy!r}")
