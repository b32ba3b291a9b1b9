"""H_train kept between selection rounds: keyed on the model's row version, carried through densification.

``HTrainCache(hessian).get(model, views, sh_degree) -> HTrain``: the sum of the training views' Hessian
diagonals for the rows of ``model`` (a ``splat.model.Gaussians``, e.g. a trainer snapshot).

- Same model rows as last time (``lineage`` and ``row_version`` unchanged): only views not yet in
  H_train are computed and added.
- Rows changed (prune, clone, split, reorder; ``Gaussians.select/extend``): rows are carried through
  ``model.rows_from(ids)``: kept rows copied, split or cloned rows inherit their parent's row; then
  the new views are added. Rows with no ancestor (Gaussians appended from outside, e.g. lifted from
  a new view) make it rebuild from every view (``orphans="rebuild"``) or start at zero, i.e. never
  seen (``orphans="zero"``).
- Another model, a changed SH degree (the colour columns change) or a view that left the list:
  rebuilt from every view.

Each view's rows are computed at the parameters of the round it was added (as the runtime has
always done): carried rows equal a rebuild exactly where neither their Gaussians nor those in front
of or behind them changed. ``last`` tells what the latest ``get`` did.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.types import RasterCamera
from nbs_edge.splat.views import TrainingView

HessianFn = Callable[[GaussianParams, RasterCamera], ViewHessian]


@dataclass
class CacheStats:
    """What one ``get`` did."""

    action: Literal["reused", "carried", "rebuilt"]
    reason: str  # why it rebuilt ("" otherwise)
    views_computed: int  # view Hessians computed in this call
    views_total: int
    rows_kept: int = 0  # carried: rows copied as they were
    rows_inherited: int = 0  # carried: split / cloned rows that took their parent's row
    rows_orphan: int = 0  # rows without an ancestor (zeroed, or the reason for a rebuild)
    seconds: float = 0.0


class HTrainCache:
    """H_train for the supervisor's selection and the benchmarks (module docstring)."""

    def __init__(self, hessian: HessianFn, orphans: Literal["rebuild", "zero"] = "rebuild") -> None:
        if orphans not in ("rebuild", "zero"):
            raise DataError(f"HTrainCache: orphans must be 'rebuild' or 'zero', got {orphans!r}")
        self.hessian = hessian
        self.orphans = orphans
        self.h_train: HTrain | None = None
        self.last: CacheStats | None = None
        self._key: tuple[str, int, int] | None = None  # (lineage, row_version, sh_degree)
        self._ids: Tensor | None = None  # row ids of the rows of h_train
        self._views: list[str] = []

    def clear(self) -> None:
        self.h_train, self._key, self._ids, self._views = None, None, None, []

    def get(self, model: Gaussians, views: Sequence[TrainingView], sh_degree: int) -> HTrain:
        """H_train of ``views`` (by name) for the rows of ``model`` at SH degree ``sh_degree``."""
        t0 = time.perf_counter()
        names = [v.name for v in views]
        if len(set(names)) != len(names):
            raise DataError(f"HTrainCache.get: view names must be unique, got {names}")
        key = (model.lineage, model.row_version, int(sh_degree))
        reason = self._rebuild_reason(model, names, key)
        action: Literal["reused", "carried", "rebuilt"] = "reused"
        kept = inherited = orphans = 0
        if not reason and key != self._key:
            assert self.h_train is not None and self._ids is not None
            src = model.rows_from(self._ids)
            orphans = int((src < 0).sum())
            if orphans and self.orphans == "rebuild":
                reason = f"{orphans} rows without an ancestor"
            else:
                found = src >= 0
                kept = int((found & (self._ids[src.clamp_min(0)] == model.row_ids)).sum()) if len(src) else 0
                inherited = int(found.sum()) - kept
                self.h_train.take(src)
                action = "carried"
        if reason:
            self.clear()
            action = "rebuilt"
        todo = [v for v in views if v.name not in self._views]
        for v in todo:
            cam = v.raster_camera
            h = self.hessian(GaussianParams.from_model(model, cam, sh_degree), cam)
            if self.h_train is None:
                self.h_train = HTrain(h.num_gaussians, int(h.rgb.shape[1]))
            self.h_train.add(h)
            self._views.append(v.name)
        if self.h_train is None:  # no views: nothing is known yet
            raise DataError("HTrainCache.get: no training views")
        self._key, self._ids = key, model.row_ids.clone()
        self.last = CacheStats(action, reason, len(todo), len(views), kept, inherited, orphans,
                               time.perf_counter() - t0)
        return self.h_train

    def _rebuild_reason(self, model: Gaussians, names: list[str], key: tuple[str, int, int]) -> str:
        if self._key is None or self.h_train is None:
            return "empty"
        if key[0] != self._key[0]:
            return "another model"
        if key[2] != self._key[2]:
            return f"SH degree {self._key[2]} -> {key[2]}"
        if not set(self._views) <= set(names):
            return "views removed"
        return ""
