"""Depth model v2 (active stereo) measured error by error: z^2 sigma_d / (f b) noise, spatial correlation,
per-frame bias, flying pixels and holes at depth edges, dropout on dark, grazing and specular surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import SimSensorConfig
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.sims.renderer import Renderer
from nbs_edge.sims.scenes import SceneObject, Texture
from nbs_edge.sims.sensor_stereo import depth_edges
from nbs_edge.sims.sensors import RgbdSensorModel
from tests.sims.conftest import plane_object, scene_of, sphere_object

CAM = PinholeCamera.from_fov(200, 150, 40.0)
EYE = np.eye(4)
QUIET = {"frame_bias_scale_std": 0.0, "frame_bias_offset_m": 0.0, "depth_quantization_m": 0.0,
         "dropout_dark": 0.0, "dropout_specular": 0.0}


def _cfg(**kw) -> SimSensorConfig:
    return SimSensorConfig(model="v2", **{**QUIET, **kw})


def _plane(z: float, albedo: float = 0.5):
    obj = plane_object(z)
    obj.texture = Texture("solid", ((albedo, albedo, albedo),))
    return Renderer(scene_of(obj)).render(CAM, EYE)


@pytest.mark.parametrize("correlated", [0.0, 0.5])
def test_noise_std_is_z_squared_sigma_d_over_f_b(correlated):
    cfg = _cfg(noise_correlated_fraction=correlated, disparity_noise_px=0.15, stereo_focal_px=430.0,
               stereo_baseline_m=0.05)
    model = RgbdSensorModel(cfg)
    stds = {}
    for z in (0.4, 1.2):
        gt = _plane(z)
        res = np.concatenate([(model.measure_depth(gt, np.random.default_rng(k)) - gt.depth).ravel()
                              for k in range(3)])
        stds[z] = res.std()
        assert res.std() == pytest.approx(z * z * 0.15 / (430.0 * 0.05), rel=0.06)
    assert stds[1.2] / stds[0.4] == pytest.approx(9.0, rel=0.1)  # z^2: (1.2 / 0.4)^2
    assert model.depth_std(0.4) == pytest.approx(0.16 * 0.15 / 21.5)


def test_noise_is_spatially_correlated_by_the_configured_share():
    gt = _plane(0.8)

    def neighbour_corr(c: float) -> float:
        d = RgbdSensorModel(_cfg(noise_correlated_fraction=c, noise_correlation_px=1.5)).measure_depth(
            gt, np.random.default_rng(3)) - gt.depth
        return float(np.corrcoef(d[:, :-1].ravel(), d[:, 1:].ravel())[0, 1])

    # smoothed white noise over sigma has autocorrelation exp(-d^2 / (4 sigma^2)) at lag d
    assert neighbour_corr(0.5) == pytest.approx(0.5 * np.exp(-1 / (4 * 1.5 ** 2)), abs=0.05)
    assert abs(neighbour_corr(0.0)) < 0.03


def test_per_frame_bias_shifts_whole_frames():
    gt = _plane(0.8)
    model = RgbdSensorModel(_cfg(disparity_noise_px=0.0, frame_bias_scale_std=0.002, frame_bias_offset_m=0.001))
    frames = [model.measure_depth(gt, np.random.default_rng(k)).astype(np.float64) - gt.depth for k in range(60)]
    assert max(float(np.ptp(f)) for f in frames) < 1e-6  # one bias per frame, no per-pixel noise here
    means = np.array([f.mean() for f in frames])
    assert means.std() == pytest.approx(np.hypot(0.8 * 0.002, 0.001), rel=0.25)


def test_flying_pixels_and_holes_at_depth_edges():
    scene = scene_of(plane_object(1.5, instance_id=1), sphere_object((0.0, 0.0, 0.8), 0.12))
    gt = Renderer(scene).render(CAM, EYE)
    cfg = _cfg(disparity_noise_px=0.0, flying_pixel_fraction=0.5, edge_jump_m=0.02, edge_band_px=1,
               grazing_angle_deg=90.0, dropout_grazing_start_deg=90.0)
    d = RgbdSensorModel(cfg).measure_depth(gt, np.random.default_rng(0)).astype(np.float64)
    z = gt.depth.astype(np.float64)
    edge = depth_edges(z, 0.02, 1) & (z > 0)
    assert edge.sum() > 200
    assert np.array_equal(d[~edge], z[~edge])  # nothing else changes here
    holes = (d[edge] == 0).mean()
    assert holes == pytest.approx(0.5, abs=4 / np.sqrt(edge.sum()))
    flying = edge & (d > 0)
    pad = np.pad(z, 1, mode="edge")
    win = np.stack([pad[dy:dy + z.shape[0], dx:dx + z.shape[1]] for dy in range(3) for dx in range(3)])
    near, far = win.min(0), win.max(0)
    assert np.all((d[flying] >= near[flying] - 1e-9) & (d[flying] <= far[flying] + 1e-9))
    off = np.abs(d[flying] - z[flying]) > 0.05  # between the surfaces, far from the true one
    assert off.mean() > 0.25
    v1 = RgbdSensorModel(SimSensorConfig(model="v1")).measure_depth(gt, np.random.default_rng(0))
    assert np.all(v1[depth_edges(z, 0.03, 0) & (z > 0)] == 0)  # the old model: holes only


def test_dropout_on_dark_surfaces_in_blobs():
    dark = _plane(0.8, albedo=0.03)
    lum = dark.color_f.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    expected = float(np.mean(0.7 * np.clip(1 - lum / 0.08, 0, 1)))
    assert 0.2 < expected < 0.65  # the scene exercises the ramp
    model = RgbdSensorModel(_cfg(dropout_dark=0.7, dropout_dark_luminance=0.08, dropout_blob_px=1.5))
    fr = [(model.measure_depth(dark, np.random.default_rng(k)) == 0) for k in range(4)]
    rate = float(np.mean(fr))
    assert rate == pytest.approx(expected, abs=0.05)
    h = fr[0]
    p_next = float((h[:, :-1] & h[:, 1:]).sum() / max(h[:, :-1].sum(), 1))
    assert p_next > rate + 0.15  # holes cluster
    bright = _plane(0.8, albedo=0.6)
    assert float((model.measure_depth(bright, np.random.default_rng(0)) == 0).mean()) < 0.002


def test_dropout_grows_with_incidence_to_certain_at_the_grazing_limit():
    model = RgbdSensorModel(_cfg(dropout_grazing_start_deg=60.0, grazing_angle_deg=80.0, dropout_blob_px=0.0))
    angles, holes = [], []
    for centre_deg in (50.0, 70.0, 80.0):  # a floor seen from 0.6 m at three tilts: incidences 35-95 deg
        T = look_at([0.0, 0.0, 0.6], [0.0, 0.6 * np.tan(np.deg2rad(centre_deg)), 0.0], up=(0.0, 0.0, -1.0))
        gt = Renderer(scene_of(plane_object(0.0))).render(CAM, T)
        angles.append(np.rad2deg(np.arccos(np.clip(gt.cos_incidence[gt.hit], 0, 1))))
        holes.append(np.mean([(model.measure_depth(gt, np.random.default_rng(k)) == 0)[gt.hit] for k in range(4)],
                             axis=0))
    angle, hole = np.concatenate(angles), np.concatenate(holes)
    steep_ok = angle < 58
    assert steep_ok.sum() > 500 and hole[steep_ok].mean() < 0.01
    assert np.all(hole[angle > 80.5] == 1.0)
    mid = (angle > 68) & (angle < 72)
    c0, c1 = np.cos(np.deg2rad(60)), np.cos(np.deg2rad(80))
    assert hole[mid].mean() == pytest.approx(np.mean((c0 - np.cos(np.deg2rad(angle[mid]))) / (c0 - c1)), abs=0.05)


def test_dropout_on_specular_surfaces():
    scene = scene_of(plane_object(1.5, instance_id=1), sphere_object((0.0, 0.0, 0.8), 0.15, specular=True))
    gt = Renderer(scene).render(CAM, EYE)
    spec = gt.specular & (gt.cos_incidence > 0.8)
    model = RgbdSensorModel(_cfg(specular_depth="true", dropout_specular=0.5, dropout_blob_px=0.0))
    rate = np.mean([(model.measure_depth(gt, np.random.default_rng(k)) == 0)[spec].mean() for k in range(4)])
    assert rate == pytest.approx(0.5, abs=0.05)


def test_dark_object_is_a_scene_object_too():
    """Dark objects in the built-in scenes drop out as well (the sim does not single out the target)."""
    obj = sphere_object((0.0, 0.0, 0.8), 0.15)
    obj = SceneObject(obj.name, obj.instance_id, obj.vertices, obj.faces, Texture("solid", ((0.02, 0.02, 0.02),)),
                      is_target=True)
    gt = Renderer(scene_of(plane_object(1.5, instance_id=1), obj)).render(CAM, EYE)
    d = RgbdSensorModel(SimSensorConfig()).measure_depth(gt, np.random.default_rng(0))
    inner = gt.object_mask & (gt.cos_incidence > 0.8)
    assert (d[inner] == 0).mean() > 0.3
