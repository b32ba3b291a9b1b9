"""What only a simulated or recorded world knows: the ``GroundTruth`` seam of a :class:`~nbs_edge.hal.rig.Rig`.

The supervisor and the CLI tools ask ``rig.truth`` and get real answers (twins) or "none"
(:class:`NoTruth`, every real rig). There is no ``if mock`` anywhere else.

- ``prior_models()``: the twin's simulated priors, objects that already follow the priors'
  Protocols (``MonoDepth.predict(view)``/``output_kind``, ``MaskGenerator.generate(view)``,
  ``ObjectMasker.start(view, uv)``/``track(view)``); they find each view's truth by the source
  frame's provenance carried in the ``PriorView`` (``seq``, ``t_device_ns``).
- ``object_prompt(frame)``: the operator's click on the object in the first view.
- ``candidate_pool()``: the only camera poses the rig can reach (a replayed capture), or None.
- ``heldout_views(n, seed)``: evaluation views that are never trained on.
- ``touch_truth()``: the world's surface for the touch stage's metrics, or None.
- ``tactile_depth(sensor)``: the twin's simulated DenseTact depth network for that tactile device (an
  object following ``nbs_edge.touch.depth_model.TactileDepth``), or None: a real sensor needs its model file.
- ``calibration()``: what calibration is checked against (true lens, hand-eye, board, gel), or None.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import RgbdFrame


@dataclass(frozen=True, eq=False)
class HeldOutView:
    """One evaluation view: exact colour [H, W, 3] float [0, 1], depth [H, W] (0 = none), object mask [H, W] bool."""

    T_world_camera: np.ndarray  # [4, 4]
    camera: PinholeCamera
    color: np.ndarray
    depth: np.ndarray
    object_mask: np.ndarray
    name: str


@dataclass(frozen=True, eq=False)
class PriorModels:
    """A twin's simulated priors (each follows the matching Protocol of ``nbs_edge.priors``)."""

    mono_depth: Any
    masks: Any
    object_masker: Any


@dataclass(frozen=True, eq=False)
class TouchTruth:
    """The object's true surface: points [N, 3] and outward normals [N, 3] in the base frame (m)."""

    points: np.ndarray
    normals: np.ndarray
    object_points: np.ndarray  # [M, 3] the target object's surface samples (metrics)
    object_normals: np.ndarray | None = None  # [M, 3] their outward normals


@runtime_checkable
class GroundTruth(Protocol):
    """See the module docstring; every method may answer None (or an empty list)."""

    @property
    def available(self) -> bool: ...

    def prior_models(self) -> PriorModels | None: ...

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None: ...

    def candidate_pool(self) -> np.ndarray | None: ...

    def heldout_views(self, n: int, seed: int = 0) -> list[HeldOutView]: ...

    def touch_truth(self) -> TouchTruth | None: ...

    def tactile_depth(self, sensor: Any) -> Any | None: ...

    def calibration(self) -> dict[str, Any] | None: ...


class NoTruth:
    """The truth of a real rig: nothing is known beyond the sensors."""

    available = False

    def prior_models(self) -> PriorModels | None:
        return None

    def object_prompt(self, frame: RgbdFrame) -> tuple[float, float] | None:
        return None

    def candidate_pool(self) -> np.ndarray | None:
        return None

    def heldout_views(self, n: int, seed: int = 0) -> list[HeldOutView]:
        return []

    def touch_truth(self) -> TouchTruth | None:
        return None

    def tactile_depth(self, sensor: Any) -> Any | None:
        return None

    def calibration(self) -> dict[str, Any] | None:
        return None


def prompt_on_mask(mask: np.ndarray) -> tuple[float, float] | None:
    """A pixel centre (u, v) on ``mask`` [H, W] bool nearest its centre of mass (None for an empty mask)."""
    if not mask.any():
        return None
    v, u = np.nonzero(mask)
    i = int(np.argmin((u - u.mean()) ** 2 + (v - v.mean()) ** 2))
    return float(u[i]) + 0.5, float(v[i]) + 0.5


__all__ = ["GroundTruth", "HeldOutView", "NoTruth", "PriorModels", "TouchTruth", "prompt_on_mask"]
