"""The run's geometry figures beyond D-ABS: the surface error of the final model against the twin's object."""

from __future__ import annotations

import math
from typing import Any

from nbs_edge.splat.metrics import surface_error
from nbs_edge.supervisor.state import RunState

SURFACE_KEYS = ("surface_error_m", "surface_to_model_m", "model_to_surface_m")


def surface_figures(run: RunState) -> dict[str, Any]:
    """``surface_error_m`` (symmetric), ``surface_to_model_m``, ``model_to_surface_m`` and ``surface_gaussians``
    of the current model (splat.metrics.surface_error against ``rig.truth.touch_truth().object_points``, the table
    plane left out); NaN on a rig without that truth."""
    none: dict[str, Any] = {**dict.fromkeys(SURFACE_KEYS, math.nan), "surface_gaussians": 0}
    truth = run.rig.truth.touch_truth() if run.rig.truth.available else None
    if run.trainer is None or truth is None or len(truth.object_points) == 0:
        return none
    model = run.trainer.snapshot()
    e = surface_error(model.means, model.opacities, truth.object_points, ground_z=run.cfg.planning.table_height_m)
    return {"surface_error_m": e.symmetric_m, "surface_to_model_m": e.to_model_m,
            "model_to_surface_m": e.to_surface_m, "surface_gaussians": e.gaussians}
