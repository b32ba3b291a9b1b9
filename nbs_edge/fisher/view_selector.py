"""Choosing the next view: the configured strategy and the one place H_train is built and kept.

H_train, the Fisher information of the training views, is extended with each view added since
the last selection and rebuilt when densification changed the set of Gaussians (its rows no
longer correspond to the model's).
"""

from __future__ import annotations

from collections.abc import Sequence

from nbs_edge.config import FisherConfig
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
        self._h_train: HTrain | None = None
        self._h_views: set[str] = set()
        self._h_n = -1

    @property
    def uses_fisher(self) -> bool:
        return isinstance(self.strategy, FisherStrategy)

    def h_train(self, model: Gaussians, views: Sequence[TrainingView], sh_degree: int) -> HTrain | None:
        """H_train of ``views`` on ``model`` (None for strategies without Fisher information, or no views)."""
        if not isinstance(self.strategy, FisherStrategy) or not views:
            return None
        n = model.num_gaussians
        if self._h_train is None or n != self._h_n:
            self._h_train, self._h_views, self._h_n = None, set(), n
        for v in [v for v in views if v.name not in self._h_views]:
            cam = v.raster_camera
            h = self.strategy.hessian(GaussianParams.from_model(model, cam, sh_degree), cam)
            if self._h_train is None:
                self._h_train = HTrain(h.num_gaussians, int(h.rgb.shape[1]))
            self._h_train.add(h)
            self._h_views.add(v.name)
        return self._h_train

    def select(self, model: Gaussians, views: Sequence[TrainingView], cameras: Sequence[RasterCamera],
               sh_degree: int, budget_s: float | None = None) -> Selection:
        """Score the candidate ``cameras`` within ``budget_s`` (blocking; anytime: the best so far)."""
        h_train = self.h_train(model, views, sh_degree)
        ctx = SelectionContext(params=lambda cam: GaussianParams.from_model(model, cam, sh_degree),
                               h_train=h_train, taken=[v.raster_camera for v in views])
        return self.strategy.select(list(cameras), ctx, budget_s=budget_s, k=1)
