"""What the prior simulators need from the world for one view (all of it recorded on ``/gt`` topics)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.sims.renderer import RenderResult


@dataclass(frozen=True, eq=False)
class ViewTruth:
    """Ground truth of one view and the seed of its simulated prior errors.

    depth: [H, W] float32 true z-depth (m, 0 = nothing hit)  -> ``/gt/camera/<id>/depth``
    instances: [H, W] int32 instance ids (0 = nothing hit)    -> ``/gt/camera/<id>/instances``
    object_mask: [H, W] bool target-object pixels              -> ``/gt/camera/<id>/object_mask``
    seed: int, per-view seed of the errors (scene seed and frame sequence; ``view_seed``)
    """

    depth: np.ndarray
    instances: np.ndarray
    object_mask: np.ndarray
    seed: int = 0

    def __post_init__(self) -> None:
        shape = np.shape(self.depth)
        if len(shape) != 2 or np.shape(self.instances) != shape or np.shape(self.object_mask) != shape:
            raise DataError(f"ViewTruth: depth, instances and object_mask must share one HxW shape, got "
                            f"{np.shape(self.depth)}, {np.shape(self.instances)}, {np.shape(self.object_mask)}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    @classmethod
    def from_render(cls, gt: RenderResult, seed: int) -> ViewTruth:
        return cls(gt.depth, gt.instances, gt.object_mask, int(seed))


def view_seed(scene_seed: int, seq: int) -> int:
    """The per-view seed used by the sim priors for frame ``seq`` of a run with ``scene_seed``."""
    return int(np.random.SeedSequence([int(scene_seed), 0x5EED, int(seq)]).generate_state(1)[0])
