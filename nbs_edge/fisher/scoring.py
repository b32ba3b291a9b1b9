"""FisherRF scores: score(c) = sum H_cand / (H_train + lambda), colour/depth weights, H_train accumulator.

    H = rgb_weight * H_rgb + depth_weight * H_depth              (both for the candidate and H_train)
    per_parameter:  score = sum_{i, theta} H_cand[i, theta] / (H_train[i, theta] + lambda)
    per_gaussian:   score = sum_i (sum_theta H_cand[i, theta]) / (sum_theta H_train[i, theta] + lambda)

Defined results: zero training views -> H_train = 0, score = sum H_cand / lambda (ranking still
valid); a candidate that sees nothing -> H_cand = 0 -> score 0; NaN or inf in a Hessian ->
``DataError`` naming which (the selector records that candidate as unscored and goes on).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nbs_edge.config import FisherConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian

PRESETS: dict[str, tuple[float, float]] = {"rgb": (1.0, 0.0), "depth": (0.0, 1.0), "combined": (0.1, 1.0)}
REDUCTIONS = ("per_parameter", "per_gaussian")
MASK_THRESHOLD = 0.5  # object-mask probability at or below which a Gaussian's H_cand is zeroed


@dataclass(frozen=True)
class ScoreWeights:
    rgb: float
    depth: float

    @classmethod
    def preset(cls, name: str) -> ScoreWeights:
        if name not in PRESETS:
            raise DataError(f"fisher: weight preset must be one of {tuple(PRESETS)}, got {name!r}")
        return cls(*PRESETS[name])

    @classmethod
    def from_config(cls, cfg: FisherConfig) -> ScoreWeights:
        """The strategy's preset ('fisher-depth' -> depth), overridden by rgb_weight / depth_weight."""
        name = cfg.strategy.removeprefix("fisher-")
        base = cls.preset(name) if name in PRESETS else cls(*PRESETS["depth"])
        return cls(base.rgb if cfg.rgb_weight is None else cfg.rgb_weight,
                   base.depth if cfg.depth_weight is None else cfg.depth_weight)


def combine(h: ViewHessian | HTrain, weights: ScoreWeights) -> Tensor:
    """rgb_weight * H_rgb + depth_weight * H_depth  [N, P]."""
    out = h.rgb * weights.rgb if weights.rgb else torch.zeros_like(h.rgb)
    return out + h.depth * weights.depth if weights.depth else out


def _check_finite(name: str, t: Tensor) -> None:
    if t.numel() and not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).any(dim=1).sum())
        raise DataError(f"fisher score: {name} has NaN/inf entries for {bad} Gaussians")


def apply_mask(H_cand: Tensor, object_prob: Tensor | None) -> Tensor:
    """Zero H_cand rows [N, P] of Gaussians whose object probability [N] is <= 0.5 (touch scoring)."""
    if object_prob is None:
        return H_cand
    if tuple(object_prob.shape) != (H_cand.shape[0],):
        raise DataError(f"fisher score: object mask must be [N={H_cand.shape[0]}], got {tuple(object_prob.shape)}")
    return torch.where((object_prob > MASK_THRESHOLD)[:, None], H_cand, torch.zeros_like(H_cand))


def score_matrices(H_cand: Tensor, H_train: Tensor, lam: float, reduction: str = "per_parameter") -> float:
    """sum H_cand / (H_train + lambda) for combined [N, P] matrices (see module docstring)."""
    if reduction not in REDUCTIONS:
        raise DataError(f"fisher score: reduction must be one of {REDUCTIONS}, got {reduction!r}")
    if H_cand.shape != H_train.shape:
        raise DataError(f"fisher score: H_cand {tuple(H_cand.shape)} and H_train {tuple(H_train.shape)} differ; "
                        "remap H_train after densification (HTrain.select / extend)")
    if lam <= 0:
        raise DataError(f"fisher score: lambda must be > 0, got {lam}")
    _check_finite("H_cand", H_cand)
    _check_finite("H_train", H_train)
    Hc, Ht = H_cand.double(), H_train.double()
    if reduction == "per_gaussian":
        Hc, Ht = Hc.sum(dim=1), Ht.sum(dim=1)
    return float((Hc / (Ht + lam)).sum())


def score(h_cand: ViewHessian, h_train: HTrain, weights: ScoreWeights, lam: float = 1e-6,
          reduction: str = "per_parameter", object_prob: Tensor | None = None) -> float:
    """FisherRF score of one candidate view against the accumulated training Hessian."""
    H_c = apply_mask(combine(h_cand, weights), object_prob)
    return score_matrices(H_c, combine(h_train, weights), lam, reduction)


class HTrain:
    """Sum of the training views' diagonal Hessians, kept up to date as views are added.

    Densification changes the rows: ``select(index)`` keeps rows ``index`` (pruning, reordering,
    in the same order as the model's ``select``); ``extend(n, parents=None)`` appends n rows that
    start at zero (never seen: most uncertain) or, with ``parents`` [n], copy their parent's rows
    (a split/cloned Gaussian inherits what was known about its parent). ``recompute`` rebuilds
    from scratch when the rows can no longer be mapped.
    """

    def __init__(self, num_gaussians: int, num_params: int, dtype: torch.dtype = torch.float64):
        self.rgb = torch.zeros(num_gaussians, num_params, dtype=dtype)
        self.depth = torch.zeros(num_gaussians, num_params, dtype=dtype)
        self.num_views = 0

    @property
    def num_gaussians(self) -> int:
        return int(self.rgb.shape[0])

    def copy(self) -> HTrain:
        out = HTrain(0, self.rgb.shape[1], self.rgb.dtype)
        out.rgb, out.depth, out.num_views = self.rgb.clone(), self.depth.clone(), self.num_views
        return out

    def add(self, h: ViewHessian) -> None:
        """Accumulate one view's Hessian (same Gaussian rows)."""
        if h.rgb.shape != self.rgb.shape:
            raise DataError(f"HTrain.add: view Hessian {tuple(h.rgb.shape)} does not match H_train "
                            f"{tuple(self.rgb.shape)}; remap H_train after densification first")
        for name, t in (("rgb", h.rgb), ("depth", h.depth)):
            if not bool(torch.isfinite(t).all()):
                raise DataError(f"HTrain.add: view Hessian ({name}) has NaN/inf; not added")
        self.rgb += h.rgb.to(self.rgb.dtype)
        self.depth += h.depth.to(self.depth.dtype)
        self.num_views += 1

    def select(self, index: Tensor) -> None:
        """Keep rows ``index`` [M] (long or bool mask), as the model's row selection does."""
        self.rgb, self.depth = self.rgb[index], self.depth[index]

    def extend(self, n: int, parents: Tensor | None = None) -> None:
        """Append n rows: zeros, or copies of rows ``parents`` [n]."""
        if parents is not None:
            if tuple(parents.shape) != (n,):
                raise DataError(f"HTrain.extend: parents must be [{n}], got {tuple(parents.shape)}")
            new_rgb, new_depth = self.rgb[parents.long()], self.depth[parents.long()]
        else:
            new_rgb = self.rgb.new_zeros(n, self.rgb.shape[1])
            new_depth = new_rgb.clone()
        self.rgb = torch.cat([self.rgb, new_rgb])
        self.depth = torch.cat([self.depth, new_depth])

    @classmethod
    def recompute(cls, hessians: list[ViewHessian], num_gaussians: int, num_params: int) -> HTrain:
        out = cls(num_gaussians, num_params)
        for h in hessians:
            out.add(h)
        return out
