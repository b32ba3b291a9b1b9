"""On the few-shot benchmark's sim bunny capture: per-mask alignment beats global on every view."""

from __future__ import annotations

import numpy as np
import pytest

fewshot = pytest.importorskip("bench.fewshot")


@pytest.fixture(scope="module")
def renderer():
    from nbs_edge.sims.renderer import Renderer
    from nbs_edge.sims.scenes import build_scene

    return Renderer(build_scene(fewshot.SCENE, 0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_per_mask_depth_error_is_lower_than_global_on_every_view(seed, renderer):
    cap = fewshot.capture(seed, quick=False, renderer=renderer)
    errors = fewshot.depth_errors(cap)
    assert len(errors) == fewshot.VIEWS
    for e in errors:
        assert e["per_mask"] < e["global"], e
    # and on the object, where the per-segment mono-depth error is largest, by a wide margin overall
    assert np.mean([e["object_per_mask"] for e in errors]) < 0.5 * np.mean([e["object_global"] for e in errors])
    # every view got an object mask from the first view's prompt, and the report adds up
    for p in cap.priors:
        assert p.object_mask is not None and p.object_mask.any()
        assert p.report.fitted + p.report.fell_back + p.report.empty == p.report.n_masks
