"""Plug-ins whose methods take ``(rgb, truth)`` instead of a PriorView (the sims' simulators).

The priors never import the sims: an adapter calls the plug-in with ``view.rgb`` and
``view.extras[key]`` (the view's ground truth, put there by whoever builds the PriorView).
``adapt_*`` leave objects that already follow the priors' interfaces untouched.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.priors.alignment import MonoKind
from nbs_edge.priors.views import PriorView, check_masks

TRUTH_KEY = "truth"


def _takes_two(method: Any) -> bool:
    try:
        params = [p for p in inspect.signature(method).parameters.values()
                  if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    except (TypeError, ValueError):
        return False
    return len(params) >= 2


def _truth(view: PriorView, key: str, who: str) -> Any:
    if key not in view.extras:
        raise DataError(f"{who} (view {view.view_id}): the plug-in needs view.extras['{key}'] (the view's truth)")
    return view.extras[key]


class TruthMonoDepth:
    """MonoDepth over ``plugin.predict(rgb, truth)``."""

    def __init__(self, plugin: Any, output_kind: MonoKind = "relative_inverse", key: str = TRUTH_KEY) -> None:
        self.plugin, self.output_kind, self.key = plugin, output_kind, key

    def predict(self, view: PriorView) -> np.ndarray:
        return np.asarray(self.plugin.predict(view.rgb, _truth(view, self.key, "mono depth plug-in")), np.float32)


class TruthMaskGenerator:
    """MaskGenerator over ``plugin.generate(rgb, truth)`` (a list or array of [H, W] masks, in order)."""

    def __init__(self, plugin: Any, key: str = TRUTH_KEY) -> None:
        self.plugin, self.key = plugin, key

    def generate(self, view: PriorView) -> np.ndarray:
        masks = self.plugin.generate(view.rgb, _truth(view, self.key, "mask plug-in"))
        arr = np.stack(list(masks)) if len(masks) else np.zeros((0, *view.shape), bool)
        return check_masks(arr, view.shape, f"mask plug-in (view {view.view_id}): ")


class TruthObjectMasker:
    """ObjectMasker over ``plugin.point_prompt(truth, uv)`` and ``plugin.object_mask(truth)``."""

    def __init__(self, plugin: Any, key: str = TRUTH_KEY) -> None:
        self.plugin, self.key = plugin, key

    def start(self, view: PriorView, point_uv: tuple[float, float]) -> np.ndarray:
        return np.asarray(self.plugin.point_prompt(_truth(view, self.key, "object plug-in"), point_uv), bool)

    def track(self, view: PriorView) -> np.ndarray:
        return np.asarray(self.plugin.object_mask(_truth(view, self.key, "object plug-in")), bool)


def adapt_mono(plugin: Any, output_kind: MonoKind = "relative_inverse") -> Any:
    """``plugin`` if it has ``predict(view)`` and ``output_kind``, else a TruthMonoDepth around it."""
    if hasattr(plugin, "output_kind") and not _takes_two(plugin.predict):
        return plugin
    return TruthMonoDepth(plugin, getattr(plugin, "output_kind", output_kind))


def adapt_masks(plugin: Any) -> Any:
    """``plugin`` if it has ``generate(view)``, else a TruthMaskGenerator around it."""
    return TruthMaskGenerator(plugin) if _takes_two(plugin.generate) else plugin


def adapt_object(plugin: Any) -> Any:
    """``plugin`` if it has ``start``/``track``, else a TruthObjectMasker (``point_prompt``/``object_mask``)."""
    return plugin if hasattr(plugin, "start") and hasattr(plugin, "track") else TruthObjectMasker(plugin)
