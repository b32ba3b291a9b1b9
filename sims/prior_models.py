"""The sims' prior simulators behind the priors' Protocols, for a :class:`~nbs_edge.hal.truth.GroundTruth`.

``SimMonoDepth.predict(rgb, truth)`` and ``SimMaskGenerator.generate(rgb, truth)`` need the view's
:class:`ViewTruth`; these adapters take a ``PriorView`` like any prior model and look its truth up
with ``lookup(view)`` (by the source frame's ``seq`` or ``t_device_ns``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nbs_edge.hal.truth import PriorModels
from nbs_edge.priors.views import PriorView, check_masks
from nbs_edge.sims.sensor_masks import SimMaskGenerator
from nbs_edge.sims.sensor_mono import SimMonoDepth
from nbs_edge.sims.view_truth import ViewTruth

TruthLookup = Callable[[PriorView], ViewTruth]


class SimMonoModel:
    """MonoDepth: relative inverse depth [H, W] float32 from the mono-depth simulator."""

    output_kind = "relative_inverse"

    def __init__(self, sim: SimMonoDepth, lookup: TruthLookup) -> None:
        self.sim, self.lookup = sim, lookup

    def predict(self, view: PriorView) -> np.ndarray:
        return np.asarray(self.sim.predict(view.rgb, self.lookup(view)), np.float32)


class SimMaskModel:
    """MaskGenerator: masks [M, H, W] bool from the mask simulator, in its order."""

    def __init__(self, sim: SimMaskGenerator, lookup: TruthLookup) -> None:
        self.sim, self.lookup = sim, lookup

    def generate(self, view: PriorView) -> np.ndarray:
        masks = self.sim.generate(view.rgb, self.lookup(view))
        arr = np.stack(list(masks)) if len(masks) else np.zeros((0, *view.shape), bool)
        return check_masks(arr, view.shape, f"sim masks (view {view.view_id}): ")


class SimObjectModel:
    """ObjectMasker: the simulated SAM2 object track (point prompt, then tracking)."""

    def __init__(self, sim: SimMaskGenerator, lookup: TruthLookup) -> None:
        self.sim, self.lookup = sim, lookup

    def start(self, view: PriorView, point_uv: tuple[float, float]) -> np.ndarray:
        return np.asarray(self.sim.point_prompt(self.lookup(view), point_uv), bool)

    def track(self, view: PriorView) -> np.ndarray:
        return np.asarray(self.sim.object_mask(self.lookup(view)), bool)


def sim_prior_models(mono: SimMonoDepth, masks: SimMaskGenerator, lookup: TruthLookup) -> PriorModels:
    """The three simulated prior models over one truth lookup."""
    return PriorModels(SimMonoModel(mono, lookup), SimMaskModel(masks, lookup), SimObjectModel(masks, lookup))


def lookup_in(truths: dict[Any, ViewTruth], key: str = "seq") -> TruthLookup:
    """A lookup over a dict of truths keyed by the view's ``seq`` (or ``t_device_ns``); for benchmarks and tests."""
    from nbs_edge.errors import DataError

    def lookup(view: PriorView) -> ViewTruth:
        k = getattr(view, key)
        if k not in truths:
            raise DataError(f"view {view.view_id}: no ground truth for {key}={k}")
        return truths[k]

    return lookup
