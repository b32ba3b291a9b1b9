"""The twin's simulated DenseTact network: true radial depth with noise, blur and a gel-edge bias."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.touch.depth_model import TactileDepth, make_tactile_depth


def run_twin(**tactile):
    cfg = NbsConfig()
    cfg.tactile.type = "sim"
    for k, v in tactile.items():
        setattr(cfg.sim.tactile, k, v)

    async def scenario():
        dev = registry.create("tactile", cfg, {})
        async with dev:
            frame = await dev.read(2.0)
            model = make_tactile_depth(cfg.tactile, dev.depth_model())
            assert isinstance(model, TactileDepth)
            return frame, model.predict(frame), dev.ground_truth(frame.provenance.seq), dev, model

    return asyncio.run(scenario())


def test_exact_when_the_error_model_is_off():
    frame, pred, truth, _, _ = run_twin(depth_noise_m=0.0, depth_blur_px=0.0, depth_edge_bias_m=0.0)
    np.testing.assert_allclose(pred, truth.radial_depth, atol=1e-7)
    assert (pred > 0).mean() > 0.7  # the gel disc


def test_noise_has_the_configured_spread_and_is_reproducible():
    frame, pred, truth, dev, model = run_twin(depth_noise_m=2e-4, depth_blur_px=0.0, depth_edge_bias_m=0.0)
    on = truth.radial_depth > 0
    res = (pred - truth.radial_depth)[on]
    assert abs(res.mean()) < 2e-5 and res.std() == pytest.approx(2e-4, rel=0.05)
    np.testing.assert_array_equal(model.predict(frame), pred)  # same frame, same draw


def test_edge_bias_grows_with_the_square_of_the_angle():
    frame, pred, truth, dev, _ = run_twin(depth_noise_m=0.0, depth_blur_px=0.0, depth_edge_bias_m=5e-4)
    rays = dev.camera.rays()
    theta = np.arccos(np.clip(rays[..., 2], -1, 1))
    on = truth.radial_depth > 0
    np.testing.assert_allclose((pred - truth.radial_depth)[on], 5e-4 * (theta[on] / (np.pi / 2)) ** 2, atol=1e-7)


def test_blur_keeps_the_free_gel_radius_inside_the_disc():
    frame, pred, truth, _, _ = run_twin(depth_noise_m=0.0, depth_blur_px=2.0, depth_edge_bias_m=0.0)
    on = truth.radial_depth > 0
    np.testing.assert_allclose(pred[on], truth.radial_depth[on], atol=1e-6)  # normalised inside the gel
    assert np.all(pred[~on] == 0)


def test_foreign_frame_is_refused():
    frame, _, _, dev, model = run_twin()
    other = TactileFrame(frame.image, "x", Provenance.now("other", frame.provenance.seq), frame.camera)
    with pytest.raises(DataError, match="other"):
        model.predict(other)
