"""Choosing the next view: the configured strategy and the one place H_train is built and kept.

H_train, the Fisher information of the training views, lives in an :class:`HTrainCache`: extended
with each view added since the last selection, carried through densification (kept rows copied,
split or cloned rows inherited), rebuilt only when it must be.
"""

from __future__ import annotations

from collections.abc import Sequence

from nbs_edge.config import FisherConfig
from nbs_edge.fisher.h_train_cache import HTrainCache
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.fisher.selection import FisherStrategy, Selection, SelectionContext, make_strategy
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.types import RasterCamera
from nbs_edge.splat.views import TrainingView


class ViewSelector:
    """``select(model, views, candidate cameras)`` by ``fisher.strategy``; keeps H_train between calls."""

    def __init__(self, cfg: FisherConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.strategy = make_strategy(cfg, seed=seed)
        self.cache = HTrainCache(self.strategy.hessian) if isinstance(self.strategy, FisherStrategy) else None

    @property
    def uses_fisher(self) -> bool:
        return self.cache is not None

    def h_train(self, model: Gaussians, views: Sequence[TrainingView], sh_degree: int) -> HTrain | None:
        """H_train of ``views`` on ``model`` (None for strategies without Fisher information, or no views)."""
        if self.cache is None or not views:
            return None
        return self.cache.get(model, views, sh_degree)

    def select(self, model: Gaussians, views: Sequence[TrainingView], cameras: Sequence[RasterCamera],
               sh_degree: int, budget_s: float | None = None) -> Selection:
        """Score the candidate ``cameras`` within ``budget_s`` (blocking; anytime: the best so far)."""
        h_train = self.h_train(model, views, sh_degree)
        ctx = SelectionContext(params=lambda cam: GaussianParams.from_model(model, cam, sh_degree),
                               h_train=h_train, taken=[v.raster_camera for v in views])
        return self.strategy.select(list(cameras), ctx, budget_s=budget_s, k=1)
