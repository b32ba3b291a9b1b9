"""FisherRF scores: information gain of a candidate against the training Hessian, H_train accumulator.

Two ways to weigh colour against depth (``ScoreWeights.combine``):

    gain    (the paper's I = alpha I_C + beta I_D, ``fisher-combined``): one ratio per output, then weighted
            score = alpha * R(H_cand_rgb, H_train_rgb) + beta * R(H_cand_depth, H_train_depth)
    hessian (``fisher-combined-hessian``): mix the Hessians first, one ratio
            score = R(alpha H_cand_rgb + beta H_cand_depth, alpha H_train_rgb + beta H_train_depth)

    per_parameter:  R(Hc, Ht) = sum_{i, theta} Hc[i, theta] / (Ht[i, theta] + lambda)
    per_gaussian:   R(Hc, Ht) = sum_i (sum_theta Hc[i, theta]) / (sum_theta Ht[i, theta] + lambda)

With one weight zero (``rgb``, ``depth``) both are the same. With lambda -> 0 the hessian mix's
colour ratio no longer depends on alpha, so it leans to RGB; the gain mix keeps alpha's meaning.

``score_parts`` also returns the part of the score contributed by Gaussians no training view has
seen (their H_train row is 0, so they add H_cand / lambda): a candidate whose score is mostly that
(``unseen_share > DOMINATED_SHARE``) is dominated by the prior, not by what the views measured.

Defined results: zero training views -> H_train = 0, score = sum H_cand / lambda (ranking still
valid; every Gaussian unseen); a candidate that sees nothing -> H_cand = 0 -> score 0; NaN or inf
in a Hessian -> ``DataError`` naming which (the selector records that candidate as unscored and goes on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from nbs_edge.config import FisherConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian

PRESETS: dict[str, tuple[float, float, str]] = {"rgb": (1.0, 0.0, "gain"), "depth": (0.0, 1.0, "gain"),
                                                "combined": (0.1, 1.0, "gain"),
                                                "combined-hessian": (0.1, 1.0, "hessian")}
REDUCTIONS = ("per_parameter", "per_gaussian")
COMBINES = ("gain", "hessian")
DOMINATED_SHARE = 0.5  # a score more than half from unseen Gaussians is reported as dominated by 1/lambda
MASK_THRESHOLD = 0.5  # object-mask probability at or below which a Gaussian's H_cand is zeroed


@dataclass(frozen=True)
class ScoreWeights:
    rgb: float
    depth: float
    combine: str = "gain"  # COMBINES: gains combined after the ratio (paper) or Hessians before it

    def __post_init__(self) -> None:
        if self.combine not in COMBINES:
            raise DataError(f"fisher: combine must be one of {COMBINES}, got {self.combine!r}")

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
                   base.depth if cfg.depth_weight is None else cfg.depth_weight, base.combine)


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


def _check_pair(H_cand: Tensor, H_train: Tensor, lam: float, reduction: str) -> None:
    if reduction not in REDUCTIONS:
        raise DataError(f"fisher score: reduction must be one of {REDUCTIONS}, got {reduction!r}")
    if H_cand.shape != H_train.shape:
        raise DataError(f"fisher score: H_cand {tuple(H_cand.shape)} and H_train {tuple(H_train.shape)} differ; "
                        "remap H_train after densification (HTrain.select / extend)")
    if lam <= 0:
        raise DataError(f"fisher score: lambda must be > 0, got {lam}")
    _check_finite("H_cand", H_cand)
    _check_finite("H_train", H_train)


def ratio_rows(H_cand: Tensor, H_train: Tensor, lam: float, reduction: str = "per_parameter") -> Tensor:
    """Each Gaussian's term [N] (float64) of R(H_cand, H_train) (module docstring)."""
    _check_pair(H_cand, H_train, lam, reduction)
    Hc, Ht = H_cand.double(), H_train.double()
    if reduction == "per_gaussian":
        return Hc.sum(dim=1) / (Ht.sum(dim=1) + lam)
    return (Hc / (Ht + lam)).sum(dim=1)


def score_matrices(H_cand: Tensor, H_train: Tensor, lam: float, reduction: str = "per_parameter") -> float:
    """R(H_cand, H_train) = sum H_cand / (H_train + lambda) for [N, P] matrices (see module docstring)."""
    return float(ratio_rows(H_cand, H_train, lam, reduction).sum())


@dataclass(frozen=True)
class ScoreParts:
    """A candidate's score and the part of it from Gaussians no training view has seen."""

    total: float
    unseen: float

    @property
    def unseen_share(self) -> float:
        return self.unseen / self.total if self.total > 0 else 0.0

    @property
    def dominated(self) -> bool:
        """Mostly the 1/lambda term of unseen Gaussians (``DOMINATED_SHARE``)."""
        return self.unseen_share > DOMINATED_SHARE


def _rows_against(Hc: Tensor, inv: Tensor, reduction: str) -> Tensor:
    """Each Gaussian's term [N] of R given 1 / (H_train + lambda) (``HTrain.reciprocal``)."""
    if reduction == "per_gaussian":
        return Hc.double().sum(dim=1) * inv
    return (Hc.double() * inv).sum(dim=1)


def score_parts(h_cand: ViewHessian, h_train: HTrain, weights: ScoreWeights, lam: float = 1e-6,
                reduction: str = "per_parameter", object_prob: Tensor | None = None) -> ScoreParts:
    """Score (module docstring) with the unseen Gaussians' part; ``object_prob`` [N] masks H_cand (touch).

    1 / (H_train + lambda) is computed once per H_train state and setting (``HTrain.reciprocal``), so
    scoring many candidates against one H_train costs one multiply-add per entry each."""
    outputs = [(o, w) for o, w in (("rgb", weights.rgb), ("depth", weights.depth)) if w]
    if not outputs:
        raise DataError("fisher score: both weights are 0")
    if h_cand.rgb.shape != h_train.rgb.shape:
        raise DataError(f"fisher score: H_cand {tuple(h_cand.rgb.shape)} and H_train {tuple(h_train.rgb.shape)} "
                        "differ; remap H_train after densification (HTrain.select / extend)")
    if reduction not in REDUCTIONS:
        raise DataError(f"fisher score: reduction must be one of {REDUCTIONS}, got {reduction!r}")
    if lam <= 0:
        raise DataError(f"fisher score: lambda must be > 0, got {lam}")
    seen = h_train.seen(tuple(o for o, _ in outputs))
    # 1 / (H_train + lambda) is finite and > 0, so a NaN/inf entry of H_cand makes its row, and the total,
    # non-finite: one check of the total instead of one per entry (_check_finite then names the count)
    if weights.combine == "hessian":
        Hc = apply_mask(combine(h_cand, weights), object_prob)
        rows = _rows_against(Hc, h_train.reciprocal(weights, lam, reduction), reduction)
        checked = [Hc]
    else:
        rows = torch.zeros(h_train.num_gaussians, dtype=torch.float64)
        checked = []
        for o, w in outputs:
            Hc = apply_mask(getattr(h_cand, o), object_prob)
            rows += w * _rows_against(Hc, h_train.reciprocal(o, lam, reduction), reduction)
            checked.append(Hc)
    total = float(rows.sum())
    if not math.isfinite(total):
        for Hc in checked:
            _check_finite("H_cand", Hc)
    return ScoreParts(total, float(rows[~seen].sum()))


def score(h_cand: ViewHessian, h_train: HTrain, weights: ScoreWeights, lam: float = 1e-6,
          reduction: str = "per_parameter", object_prob: Tensor | None = None) -> float:
    """FisherRF score of one candidate view against the accumulated training Hessian."""
    return score_parts(h_cand, h_train, weights, lam, reduction, object_prob).total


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
        self._derived: dict[tuple, Tensor] = {}  # keyed on the tensors' identity and version (any change misses)

    def _memo(self, key: tuple, build) -> Tensor:  # noqa: ANN001
        state = (id(self.rgb), self.rgb._version, id(self.depth), self.depth._version)
        k = (state, *key)
        if k not in self._derived:
            if len(self._derived) > 16 or any(d[0] != state for d in self._derived):
                self._derived = {}
            self._derived[k] = build()
        return self._derived[k]

    def reciprocal(self, output: str | ScoreWeights, lam: float, reduction: str) -> Tensor:
        """1 / (H + lambda), float64: [N, P] per parameter, [N] per Gaussian; H is one output ('rgb', 'depth')
        or the weighted mix (``ScoreWeights``). Computed once per state of H_train."""
        def build() -> Tensor:
            H = combine(self, output) if isinstance(output, ScoreWeights) else getattr(self, output)
            _check_finite("H_train", H)
            H = H.double()
            return 1.0 / ((H.sum(dim=1) if reduction == "per_gaussian" else H) + lam)

        return self._memo(("reciprocal", output, lam, reduction), build)

    def seen(self, outputs: tuple[str, ...]) -> Tensor:
        """[N] bool: Gaussians some training view has informed on through ``outputs`` (non-zero row)."""
        def build() -> Tensor:
            out = torch.zeros(self.num_gaussians, dtype=torch.bool)
            for o in outputs:
                out |= (getattr(self, o) != 0).any(dim=1)
            return out

        return self._memo(("seen", outputs), build)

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

    def take(self, src: Tensor) -> None:
        """New rows [M] from old rows ``src`` [M] (long; -1 -> a zero row, never seen): ``Gaussians.rows_from``."""
        src = src.long()
        if src.dim() != 1 or (src.numel() and int(src.max()) >= self.num_gaussians):
            raise DataError(f"HTrain.take: src must be [M] row indices < {self.num_gaussians}")
        if self.num_gaussians == 0:
            self.rgb = self.rgb.new_zeros(src.shape[0], self.rgb.shape[1])
            self.depth = self.rgb.clone()
            return
        keep = (src >= 0)[:, None]
        self.rgb = torch.where(keep, self.rgb[src.clamp_min(0)], torch.zeros((), dtype=self.rgb.dtype))
        self.depth = torch.where(keep, self.depth[src.clamp_min(0)], torch.zeros((), dtype=self.depth.dtype))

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
