"""View-selection strategies behind one interface, anytime under a time budget, greedy batches of k.

``strategy.select(candidates, context, budget_s=None, k=1) -> Selection``; candidates are
``RasterCamera``s (the planner keeps the matching poses, same order). Strategies: ``random``,
``farthest`` (max distance from the camera centre to the nearest view already taken; with no taken
view the first candidate), ``fisher-rgb``, ``fisher-depth``, ``fisher-combined`` (the paper's
alpha I_C + beta I_D) and ``fisher-combined-hessian`` (one ratio of the mixed Hessians; scoring.py).

Anytime (fisher): candidates are scored in order; before each one the elapsed time is checked and
scoring stops once it reaches ``budget_s``, so the budget is overrun by at most one candidate's
cost. At least one candidate is always scored. Unscored candidates have score NaN.
Greedy batch: pick the best, add its Hessian to a copy of H_train, rescore the scored ones, repeat.

Every scored candidate's ``unseen_share`` (the part of its score from Gaussians that no training view
has seen, i.e. the 1/lambda term) is in the Selection; ``lambda_dominated`` lists those above
``scoring.DOMINATED_SHARE``.

Defined results: no candidates -> ``Selection(best=None, chosen=[], n_scored=0)``; a candidate whose
Hessian fails (NaN, bad shape) is recorded in ``errors`` and skipped; if none could be scored,
``best`` is None.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from nbs_edge.config import FisherConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian, compute_hessian, gram_available
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import DOMINATED_SHARE, HTrain, ScoreWeights, score, score_parts
from nbs_edge.splat.types import RasterCamera

STRATEGIES = ("random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined", "fisher-combined-hessian")
ParamsSource = GaussianParams | Callable[[RasterCamera], GaussianParams]


@dataclass
class Selection:
    """Outcome of one selection; indices refer to the candidate list passed in."""

    best: int | None
    chosen: list[int]  # greedy picks in order (chosen[0] == best)
    scores: list[float]  # first-round score per candidate, NaN where not scored
    n_scored: int
    elapsed: float  # s
    strategy: str
    estimate: bool = False  # scores come from a stochastic Hessian estimate
    errors: dict[int, str] = field(default_factory=dict)
    unseen_share: list[float] = field(default_factory=list)  # per candidate (fisher), NaN where not scored
    lambda_dominated: list[int] = field(default_factory=list)  # candidates scored mostly by unseen Gaussians
    hessians: dict[int, ViewHessian] | None = None  # the candidates' Hessians (FisherStrategy.keep_hessians)
    h_train: HTrain | None = None  # the H_train they were scored against (keep_hessians)

    def ranked(self) -> list[int]:
        """Scored candidates by descending score: the order the executor walks down."""
        ok = [i for i, s in enumerate(self.scores) if not math.isnan(s)]
        return sorted(ok, key=lambda i: -self.scores[i])


@dataclass
class SelectionContext:
    """What a strategy may look at. ``params`` is fixed or a function of the candidate camera
    (view-dependent SH colours); ``h_train`` None means zero training views."""

    params: ParamsSource | None = None
    h_train: HTrain | None = None
    taken: Sequence[RasterCamera] = ()
    object_prob: Tensor | None = None  # [N] object-mask probability (touch scoring)
    background: Tensor | None = None  # [C]


def camera_centre(camera: RasterCamera) -> np.ndarray:
    """World position (3,) of a camera from its viewmat (T_camera_world)."""
    V = camera.viewmat.detach().double().cpu().numpy()
    return -V[:3, :3].T @ V[:3, 3]


def _empty(name: str, t0: float) -> Selection:
    return Selection(None, [], [], 0, time.perf_counter() - t0, name)


class RandomStrategy:
    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def select(self, candidates: Sequence[RasterCamera], context: SelectionContext | None = None,
               budget_s: float | None = None, k: int = 1) -> Selection:
        t0 = time.perf_counter()
        if not candidates:
            return _empty(self.name, t0)
        scores = self.rng.random(len(candidates)).tolist()
        chosen = sorted(range(len(candidates)), key=lambda i: -scores[i])[:k]
        return Selection(chosen[0], chosen, scores, len(candidates), time.perf_counter() - t0, self.name)


class FarthestStrategy:
    name = "farthest"

    def select(self, candidates: Sequence[RasterCamera], context: SelectionContext | None = None,
               budget_s: float | None = None, k: int = 1) -> Selection:
        t0 = time.perf_counter()
        if not candidates:
            return _empty(self.name, t0)
        centres = np.stack([camera_centre(c) for c in candidates])
        taken = [camera_centre(c) for c in (context.taken if context else ())]

        def distances(points: list[np.ndarray]) -> np.ndarray:
            if not points:
                return np.full(len(centres), np.inf)
            return np.min(np.linalg.norm(centres[:, None] - np.stack(points)[None], axis=2), axis=1)

        first = distances(taken)
        chosen: list[int] = []
        d = first.copy()
        for _ in range(min(k, len(candidates))):
            d[chosen] = -np.inf
            best = int(np.argmax(d))
            chosen.append(best)
            taken.append(centres[best])
            d = distances(taken)
        return Selection(chosen[0], chosen, first.tolist(), len(candidates), time.perf_counter() - t0, self.name)


class FisherStrategy:
    """FisherRF expected information gain with colour/depth weights (see scoring.py)."""

    def __init__(self, weights: ScoreWeights, lam: float = 1e-6, reduction: str = "per_parameter",
                 variant: str = "per_channel", method: str = "auto", probes: int = 8, name: str = "fisher",
                 seed: int | None = None, sh_coefficients: bool = True, depth_target: str = "normalized"):
        self.weights, self.lam, self.reduction, self.variant = weights, lam, reduction, variant
        self.depth_target = depth_target
        self.method, self.probes, self.name = method, probes, name
        self.sh_coefficients = sh_coefficients  # False: colour columns are the view colour (pre-SH scores)
        self.keep_hessians = False  # True: the Selection carries the candidates' Hessians (benchmarks)
        self.generator = torch.Generator().manual_seed(seed if seed is not None else 0)

    def resolve_method(self, params: GaussianParams) -> str:
        if self.method != "auto":
            return self.method
        if gram_available():
            return "gram"
        return "hutchinson" if params.means.is_cuda else "exact"

    def hessian(self, params: GaussianParams, camera: RasterCamera, background: Tensor | None = None
                ) -> ViewHessian:
        if not self.sh_coefficients and params.sh_jac is not None:
            params = params.without_sh()
        return compute_hessian(params, camera, self.resolve_method(params), self.variant, background,
                               probes=self.probes, generator=self.generator, depth_target=self.depth_target)

    def select(self, candidates: Sequence[RasterCamera], context: SelectionContext,
               budget_s: float | None = None, k: int = 1) -> Selection:
        t0 = time.perf_counter()
        if not candidates:
            return _empty(self.name, t0)
        if context is None or context.params is None:
            raise DataError(f"{self.name}: selection needs the current model (context.params)")
        scores = [math.nan] * len(candidates)
        unseen = [math.nan] * len(candidates)
        errors: dict[int, str] = {}
        hessians: dict[int, ViewHessian] = {}
        h_train = context.h_train
        estimate = False
        for i, cam in enumerate(candidates):
            if (hessians or errors) and budget_s is not None and time.perf_counter() - t0 >= budget_s:
                break
            params = context.params(cam) if callable(context.params) else context.params
            try:
                h = self.hessian(params, cam, context.background)
                if h_train is None:  # zero training views: H_train = 0
                    h_train = HTrain(h.num_gaussians, int(h.rgb.shape[1]))
                parts = score_parts(h, h_train, self.weights, self.lam, self.reduction, context.object_prob)
                scores[i], unseen[i] = parts.total, parts.unseen_share
            except DataError as exc:
                errors[i] = str(exc)
                continue
            hessians[i] = h
            estimate = estimate or h.estimate
        chosen = self._greedy(hessians, scores, h_train, context.object_prob, k) if hessians else []
        dominated = [i for i in hessians if unseen[i] > DOMINATED_SHARE]
        keep = self.keep_hessians
        return Selection(chosen[0] if chosen else None, chosen, scores, len(hessians), time.perf_counter() - t0,
                         self.name, estimate, errors, unseen, dominated, hessians if keep else None,
                         h_train if keep else None)

    def _greedy(self, hessians: dict[int, ViewHessian], scores: list[float], h_train: HTrain,
                object_prob: Tensor | None, k: int) -> list[int]:
        current = {i: scores[i] for i in hessians}
        chosen: list[int] = []
        acc = h_train
        for step in range(min(k, len(hessians))):
            best = max((i for i in current if i not in chosen), key=lambda i: current[i])
            chosen.append(best)
            if step + 1 < min(k, len(hessians)):
                acc = acc.copy() if acc is h_train else acc
                acc.add(hessians[best])
                current = {i: score(hessians[i], acc, self.weights, self.lam, self.reduction, object_prob)
                           for i in hessians if i not in chosen}
        return chosen


def make_strategy(cfg: FisherConfig, seed: int | None = None) -> RandomStrategy | FarthestStrategy | FisherStrategy:
    """The configured strategy (``fisher.strategy``) with its weights, lambda, variant, method."""
    if cfg.strategy == "random":
        return RandomStrategy(seed)
    if cfg.strategy == "farthest":
        return FarthestStrategy()
    if cfg.strategy not in STRATEGIES:
        raise DataError(f"fisher: strategy must be one of {STRATEGIES}, got {cfg.strategy!r}")
    return FisherStrategy(ScoreWeights.from_config(cfg), cfg.lambda_, cfg.reduction, cfg.variant, cfg.method,
                          cfg.hutchinson_probes, name=cfg.strategy, seed=seed, sh_coefficients=cfg.sh_coefficients,
                          depth_target=cfg.depth_target)
