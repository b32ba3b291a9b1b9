"""Selection: candidates from the planner, scored by the configured strategy on a model snapshot.

H_train is kept between selections and extended incrementally with each added view's Hessian;
when densification changed the set of Gaussians since it was built (rows no longer correspond),
it is rebuilt over the training views on the new snapshot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.fisher.selection import FisherStrategy, Selection, SelectionContext, make_strategy
from nbs_edge.geometry import PinholeCamera
from nbs_edge.planning.candidates import CandidateGenerator, CandidatePose
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.views import raster_camera


@dataclass
class SelectionOutcome:
    candidates: list[CandidatePose]
    selection: Selection
    ranked: list[CandidatePose]


class Selector:
    def __init__(self, cfg: NbsConfig, generator: CandidateGenerator, seed: int = 0) -> None:
        self.cfg = cfg
        self.generator = generator
        self.strategy = make_strategy(cfg.fisher, seed=seed)
        self.rng = np.random.default_rng([seed, 0x5E1])
        self._h_train: HTrain | None = None
        self._h_views: set[str] = set()
        self._h_n = -1
        self.pool: np.ndarray | None = None  # [M, 4, 4] fixed candidate camera poses (replay), else sampled
        self._pool_used: set[int] = set()

    def set_pool(self, poses: np.ndarray | None) -> None:
        self.pool = poses if poses is not None and len(poses) else None

    def propose(self, q_current: np.ndarray | None, n: int | None = None) -> list[CandidatePose]:
        """Up to n feasible candidates: sampled on the sphere, or drawn from the unused pool poses."""
        n = self.cfg.planning.candidates if n is None else n
        if self.pool is None:
            center = np.asarray(self.cfg.scene.object_center, dtype=np.float64)
            return self.generator.generate(center, n, self.rng, q_current=q_current, max_rounds=20)
        free = [i for i in range(len(self.pool)) if i not in self._pool_used]
        pick = self.rng.permutation(free)[: 2 * n].tolist() if free else []
        cands = self.generator.evaluate(self.pool[pick], q_current) if pick else []
        out = []
        for i, c in zip(pick, cands, strict=True):
            if c.feasible:
                c.pool_index = i
                out.append(c)
        return out[:n]

    def mark_taken(self, cand: CandidatePose) -> None:
        i = getattr(cand, "pool_index", None)
        if i is not None:
            self._pool_used.add(int(i))

    def _h_train_for(self, model: Gaussians, views: Sequence[TrainingView], sh_degree: int) -> HTrain | None:
        if not isinstance(self.strategy, FisherStrategy) or not views:
            return None
        n = model.num_gaussians
        if self._h_train is None or n != self._h_n:
            self._h_train, self._h_views, self._h_n = None, set(), n
        todo = [v for v in views if v.name not in self._h_views]
        for v in todo:
            cam = v.raster_camera
            h = self.strategy.hessian(GaussianParams.from_model(model, cam, sh_degree), cam)
            if self._h_train is None:
                self._h_train = HTrain(h.num_gaussians, int(h.rgb.shape[1]))
            self._h_train.add(h)
            self._h_views.add(v.name)
        return self._h_train

    def select(self, model: Gaussians, views: Sequence[TrainingView], candidates: list[CandidatePose],
               camera: PinholeCamera, sh_degree: int, budget_s: float) -> SelectionOutcome:
        """Score ``candidates`` (blocking; run it in a worker thread) within ``budget_s``."""
        cams = [raster_camera(camera, c.T_base_camera) for c in candidates]
        taken = [v.raster_camera for v in views]
        h_train = self._h_train_for(model, views, sh_degree)
        ctx = SelectionContext(params=lambda cam: GaussianParams.from_model(model, cam, sh_degree),
                               h_train=h_train, taken=taken)
        sel = self.strategy.select(cams, ctx, budget_s=budget_s, k=1)
        ranked = [candidates[i] for i in sel.ranked()]
        ranked += [c for i, c in enumerate(candidates) if i not in sel.ranked()]  # unscored ones after
        return SelectionOutcome(candidates, sel, ranked)

