"""One few-shot trial: 6 posed sim views of the bunny with their priors, the rows' initial Gaussians,
training views and losses (bench.fewshot runs and reports them).

Pose noise: with ``pose_noise=True`` (every row of the benchmark) the trainer and the lifting get the
arm's reported poses (``PoseNoise``, ``SimSensorConfig.pose_noise_*``), the images come from the true
ones, so camera optimisation has something to correct; held-out views use true poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from nbs_edge.config import PriorsConfig, SimConfig, TrainConfig
from nbs_edge.geometry import PinholeCamera, inverse, look_at, transform_points
from nbs_edge.priors import PriorPipeline, PriorView, ViewPriors, lift_views
from nbs_edge.priors.lifting import knn_scale, random_quats
from nbs_edge.sims.prior_models import lookup_in, sim_prior_models
from nbs_edge.sims.renderer import Renderer, RenderResult
from nbs_edge.sims.scenes import build_scene
from nbs_edge.sims.sensors import (
    PoseNoise,
    RgbdSensorModel,
    SimMaskGenerator,
    SimMonoDepth,
    ViewTruth,
    view_seed,
)
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView

METHODS = ["no-depth", "pearson", "lift-sensor-mse", "lift-global-pearson", "lift-mask-pearson",
           "lift-mask-pearson-masktarget", "lift-mask-mse", "lift-mask-mse+normals",
           "lift-mask-mse+normals+camera-opt", "dense-depth"]
SCENE = "bunny"
VIEWS = 6
RADIUS_M = 0.4
MSE_WEIGHT = 10.0  # depth MSE in m^2 at 0.4 m range: errors of cm; weighted to matter next to RGB
PEARSON_WEIGHT = 0.1
NORMAL_WEIGHT = 0.1  # NBS_PIPELINE.md: 0.1-0.2
DENSE_SPARSE_POINTS = 300  # dense-depth: sensor pixels per view standing in for SfM points
DENSE_TV_WEIGHT = 1.0  # dense-depth: depth smoothness (total variation of the rendered depth)


@dataclass
class Capture:
    views: list[PriorView]  # with the reported poses (true ones without pose noise)
    truths: list[RenderResult]
    priors: list[ViewPriors]
    true_poses: list[np.ndarray] = field(default_factory=list)  # T_world_camera the images were taken from
    scene: str = SCENE


def camera(quick: bool) -> PinholeCamera:
    return PinholeCamera.from_fov(64, 48, 60.0) if quick else PinholeCamera.from_fov(96, 72, 60.0)


def sphere_pose(center: np.ndarray, azimuth: float, elevation: float, radius: float = RADIUS_M) -> np.ndarray:
    eye = center + radius * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                      np.sin(elevation)])
    return look_at(eye, center)


def training_poses(center: np.ndarray, seed: int) -> list[np.ndarray]:
    """6 views around the object: evenly spread azimuths with a random phase, elevations 25-60 deg."""
    rng = np.random.default_rng([seed, 6])
    phase = rng.uniform(0, 2 * np.pi)
    return [sphere_pose(center, phase + 2 * np.pi * i / VIEWS + rng.normal(0, 0.1), np.deg2rad(rng.uniform(25, 60)))
            for i in range(VIEWS)]


def heldout_poses(center: np.ndarray, n: int) -> list[np.ndarray]:
    """n fixed views (golden-angle spiral, elevations 15-70 deg), the same for every seed."""
    k = np.arange(n)
    el = np.deg2rad(15 + 55 * (k + 0.5) / n)
    az = k * np.pi * (3 - np.sqrt(5))
    return [sphere_pose(center, a, e) for a, e in zip(az, el, strict=True)]


def sim_models(sims: str) -> SimConfig:
    """The sims' sensor and prior models of version ``sims`` ("v1" reproduces the earlier results)."""
    cfg = SimConfig()
    for section in (cfg.sensor, cfg.mono, cfg.masks):
        section.model = sims  # type: ignore[assignment]
    return cfg


def capture(seed: int, quick: bool = False, renderer: Renderer | None = None, sims: str = "v1",
            pose_noise: bool = False, scene_name: str = SCENE) -> Capture:
    """The 6 training views of one trial with their priors (sim sensors and prior simulators of ``sims``)
    on the sim scene ``scene_name`` (``renderer`` must render that scene)."""
    scene = build_scene(scene_name, 0)
    renderer = renderer or Renderer(scene)
    cam = camera(quick)
    sim = sim_models(sims)
    sensor = RgbdSensorModel(sim.sensor)
    masks = SimMaskGenerator(sim.masks)
    noise = PoseNoise(sim.sensor)
    view_truths: dict[int, ViewTruth] = {}
    models = sim_prior_models(SimMonoDepth(sim.mono), masks, lookup_in(view_truths))
    pipe = PriorPipeline.from_config(PriorsConfig(), models.mono_depth, models.masks, models.object_masker)
    center = np.asarray(scene.object_center, dtype=np.float64)
    views, truths, priors, poses = [], [], [], []
    for i, T in enumerate(training_poses(center, seed)):
        gt = renderer.render(cam, T)
        rng = np.random.default_rng([seed, i, 17])
        view_truths[i] = ViewTruth.from_render(gt, view_seed(seed, i))
        T_rep = noise.perturb(T, np.random.default_rng([seed, i, 0x905E])) if pose_noise else T
        view = PriorView(sensor.measure_color(gt, rng), sensor.measure_depth(gt, rng), cam, T_rep, view_id=i, seq=i)
        prompt = None
        if i == 0:
            uv, _ = cam.project(transform_points(inverse(T_rep), center))
            prompt = (float(uv[0]), float(uv[1]))
        priors.append(pipe.process(view, prompt))
        views.append(view)
        truths.append(gt)
        poses.append(T)
    return Capture(views, truths, priors, poses, scene_name)


def depth_errors(cap: Capture) -> list[dict]:
    """Per view: mean |depth - truth| of the global and the per-mask aligned depth (pixels with truth)."""
    rows = []
    for p, gt in zip(cap.priors, cap.truths, strict=True):
        valid = gt.depth > 0
        rows.append({"view": p.view_id, "global": float(np.abs(p.depth_global - gt.depth)[valid].mean()),
                     "per_mask": float(np.abs(p.depth - gt.depth)[valid].mean()),
                     "object_global": float(np.abs(p.depth_global - gt.depth)[gt.object_mask].mean()),
                     "object_per_mask": float(np.abs(p.depth - gt.depth)[gt.object_mask].mean()),
                     "fitted": p.report.fitted, "fell_back": p.report.fell_back, "empty": p.report.empty,
                     "relabelled": p.report.relabelled, "sensor_kept": p.report.sensor_kept})
    return rows


def init_gaussians(method: str, cap: Capture, n_random: int | None, seed: int) -> Gaussians:
    lifting = PriorsConfig().lifting.model_copy(update={"fraction": 0.02, "colors": "random"})
    method = method.split("+")[0]
    if method.startswith("lift-"):
        if method == "lift-sensor-mse":
            depths = [v.depth for v in cap.views]
        elif method == "lift-global-pearson":
            depths = [p.depth_global for p in cap.priors]
        else:
            depths = [p.depth for p in cap.priors]
        g = lift_views(cap.views, depths, lifting, seed=seed)
        return Gaussians.create(torch.from_numpy(g.means), torch.from_numpy(g.scales), torch.from_numpy(g.quats),
                                torch.from_numpy(g.opacities), torch.from_numpy(g.colors))
    rng = np.random.default_rng([seed, 99])
    center = scene_center(cap)
    n = n_random or 5000
    means = center + rng.uniform(-0.3, 0.3, (n, 3))  # 3DGS random init: a box around the scene
    scales = np.repeat(knn_scale(means, 3)[:, None], 3, axis=1)
    return Gaussians.create(torch.tensor(means, dtype=torch.float32), torch.tensor(scales, dtype=torch.float32),
                            torch.tensor(random_quats(n, rng), dtype=torch.float32), 0.1,
                            torch.tensor(rng.uniform(0, 1, (n, 3)), dtype=torch.float32))


def scene_center(cap: Capture) -> np.ndarray:
    return np.asarray(build_scene(cap.scene, 0).object_center, dtype=np.float64)


def dense_depth_target(view: PriorView, priors: ViewPriors, seed: int) -> np.ndarray:
    """Dense-Depth (Chung et al. 2024): mono depth fitted globally to sparse depth points (here
    DENSE_SPARSE_POINTS sensor pixels, standing in for SfM points), negative values clamped to 0."""
    mono = priors.mono.astype(np.float64)
    d_mde = 1.0 / np.maximum(mono, 1e-6) if priors.mono_kind == "relative_inverse" else mono
    valid = np.flatnonzero(view.depth.ravel() > 0)
    rng = np.random.default_rng([seed, int(view.view_id), 0xDE])
    pick = rng.choice(valid, size=min(DENSE_SPARSE_POINTS, len(valid)), replace=False)
    A = np.stack([d_mde.ravel()[pick], np.ones(len(pick))], 1)
    (s, t), *_ = np.linalg.lstsq(A, view.depth.ravel()[pick].astype(np.float64), rcond=None)
    return np.maximum(s * d_mde + t, 0.0).astype(np.float32)


def training_views(method: str, cap: Capture, seed: int = 0) -> list[TrainingView]:
    base = method.split("+")[0]
    out = []
    for v, p in zip(cap.views, cap.priors, strict=True):
        image = torch.from_numpy(v.rgb.astype(np.float32) / 255.0)
        depth = mono = normals = None
        if base in ("pearson", "lift-global-pearson", "lift-mask-pearson"):
            mono = torch.from_numpy(p.depth_global)  # the paper's Pearson target: the globally aligned depth
        elif base == "lift-mask-pearson-masktarget":
            mono = torch.from_numpy(p.depth)
        elif base == "lift-sensor-mse":
            depth = torch.from_numpy(v.depth)
        elif base == "lift-mask-mse":
            depth = torch.from_numpy(p.depth)
        elif base == "dense-depth":
            depth = torch.from_numpy(dense_depth_target(v, p, seed))
        if "+normals" in method:
            normals = torch.from_numpy((p.normals * p.normals_valid[..., None]).astype(np.float32))
        out.append(TrainingView(image, v.camera, v.T_world_camera, depth=depth, mono_depth=mono, normals=normals,
                                name=f"train{v.view_id}"))
    return out


def train_config(method: str, steps: int) -> TrainConfig:
    base = method.split("+")[0]
    cfg = TrainConfig(steps=steps)
    losses = cfg.losses
    losses.normal = NORMAL_WEIGHT if "+normals" in method else 0.0
    losses.mask_bce = 0.0
    mse = base.endswith("mse") or base == "dense-depth"
    losses.depth_mode = "none" if base == "no-depth" else ("mse" if mse else "pearson")
    losses.depth_weight = MSE_WEIGHT if losses.depth_mode == "mse" else PEARSON_WEIGHT
    losses.depth_tv = DENSE_TV_WEIGHT if base == "dense-depth" else 0.0
    cfg.camera_opt.enabled = "+camera-opt" in method
    cfg.densify.warmup_steps = max(50, steps // 6)
    cfg.densify.every = max(25, steps // 20)
    cfg.densify.max_gaussians = 60_000
    return cfg


def heldout_views(cap: Capture, n: int, quick: bool, renderer: Renderer) -> tuple[list[TrainingView], list]:
    cam = cap.views[0].camera
    views, depths = [], []
    for i, T in enumerate(heldout_poses(scene_center(cap), n)):
        gt = renderer.render(cam, T)
        views.append(TrainingView(torch.from_numpy(gt.color_f), cam, T, depth=torch.from_numpy(gt.depth),
                                  object_mask=torch.from_numpy(gt.object_mask.astype(np.float32)), name=f"held{i}"))
        depths.append(torch.from_numpy(gt.depth))
    return views, depths
