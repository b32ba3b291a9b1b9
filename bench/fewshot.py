"""The paper's few-shot ablation on the sim bunny scene: which depth prior makes 6 views enough.

    python -m bench.fewshot [--quick] [--steps S] [--seeds 0 1 2] [--heldout 34] [--methods ...] [--name N]

Per seed: 6 training views on the upper hemisphere around the bunny (random azimuth phase and
elevations), captured by the sim sensors (RGB-D noise growing with z^2, holes), with the sims'
monocular-depth and mask simulators as priors (per-segment affine mono-depth errors, faulty
masks, a propagated object mask; per-mask alignment with the sensor-based boundary correction,
``AlignmentConfig.relabel_sigmas``). The held-out views (34, fixed, never trained on) are clean
renders. Rows (NBS_PIPELINE.md, the paper's Table):

- no-depth:            random initialisation, RGB losses only (3DGS without depth)
- pearson:             random initialisation + Pearson loss against the globally aligned mono depth
- lift-sensor-mse:     lifted sensor depth + depth MSE against the sensor depth
- lift-global-pearson: lifted globally aligned depth + Pearson
- lift-mask-pearson:   lifted per-mask aligned depth + Pearson
- lift-mask-mse:       lifted per-mask aligned depth + depth MSE against it

Every row: 0.8 L1 + 0.2 (1 - SSIM), scale regulariser, densification, the same step count and
the same number of initial Gaussians (random rows: uniform in a box around the scene centre);
normal, mask and camera terms off so that only the depth prior differs. Metrics on the held-out
views: PSNR, SSIM, D-ABS (mean |depth error| where ground truth exists), D-ABS-O (inside the
object mask). Writes bench/results/fewshot.{json,md,png}.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, set_threads  # noqa: E402
from nbs_edge.config import PriorsConfig, SimConfig, SplatConfig, TrainConfig  # noqa: E402
from nbs_edge.geometry import PinholeCamera, inverse, look_at, transform_points  # noqa: E402
from nbs_edge.priors import PriorPipeline, PriorView, ViewPriors, lift_views  # noqa: E402
from nbs_edge.priors.lifting import knn_scale, random_quats  # noqa: E402
from nbs_edge.sims.renderer import Renderer, RenderResult  # noqa: E402
from nbs_edge.sims.scenes import build_scene  # noqa: E402
from nbs_edge.sims.sensors import RgbdSensorModel, SimMaskGenerator, SimMonoDepth, ViewTruth, view_seed  # noqa: E402
from nbs_edge.splat.metrics import evaluate  # noqa: E402
from nbs_edge.splat.model import Gaussians  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402
from nbs_edge.splat.views import TrainingView  # noqa: E402

METHODS = ["no-depth", "pearson", "lift-sensor-mse", "lift-global-pearson", "lift-mask-pearson", "lift-mask-mse"]
PAPER = {  # Blender bunny, 6 views: PSNR / SSIM / LPIPS, D-ABS where given (NBS_PIPELINE.md)
    "no-depth": {"psnr": 15.66, "ssim": 0.49, "lpips": 0.53},
    "pearson": {"psnr": 18.32, "ssim": 0.54, "lpips": 0.45},
    "lift-sensor-mse": {"psnr": 19.82, "ssim": 0.58, "lpips": 0.36, "d_abs": 0.18},
    "lift-global-pearson": {"psnr": None, "ssim": None, "lpips": None},
    "lift-mask-pearson": {"psnr": 20.21, "ssim": 0.65, "lpips": 0.43},
    "lift-mask-mse": {"psnr": 20.33, "ssim": 0.67, "lpips": 0.41, "d_abs": 0.16},
}
SCENE = "bunny"
VIEWS = 6
RADIUS_M = 0.4
MSE_WEIGHT = 10.0  # depth MSE in m^2 at 0.4 m range: errors of cm; weighted to matter next to RGB
PEARSON_WEIGHT = 0.1


@dataclass
class Capture:
    views: list[PriorView]
    truths: list[RenderResult]
    priors: list[ViewPriors]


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


def capture(seed: int, quick: bool = False, renderer: Renderer | None = None, sims: str = "v1") -> Capture:
    """The 6 training views of one trial with their priors (sim sensors and prior simulators of ``sims``)."""
    scene = build_scene(SCENE, 0)
    renderer = renderer or Renderer(scene)
    cam = camera(quick)
    sim = sim_models(sims)
    sensor = RgbdSensorModel(sim.sensor)
    masks = SimMaskGenerator(sim.masks)
    pipe = PriorPipeline.from_config(PriorsConfig(), SimMonoDepth(sim.mono), masks, masks)
    center = np.asarray(scene.object_center, dtype=np.float64)
    views, truths, priors = [], [], []
    for i, T in enumerate(training_poses(center, seed)):
        gt = renderer.render(cam, T)
        rng = np.random.default_rng([seed, i, 17])
        truth = ViewTruth.from_render(gt, view_seed(seed, i))
        view = PriorView(sensor.measure_color(gt, rng), sensor.measure_depth(gt, rng), cam, T, view_id=i,
                         extras={"truth": truth})
        prompt = None
        if i == 0:
            uv, _ = cam.project(transform_points(inverse(T), center))
            prompt = (float(uv[0]), float(uv[1]))
        priors.append(pipe.process(view, prompt))
        views.append(view)
        truths.append(gt)
    return Capture(views, truths, priors)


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


def _init_gaussians(method: str, cap: Capture, n_random: int | None, seed: int) -> Gaussians:
    lifting = PriorsConfig().lifting.model_copy(update={"fraction": 0.02, "colors": "random"})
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
    center = np.mean([v.T_world_camera[:3, 3] for v in cap.views], axis=0) * 0 + _scene_center(cap)
    n = n_random or 5000
    means = center + rng.uniform(-0.3, 0.3, (n, 3))  # 3DGS random init: a box around the scene
    scales = np.repeat(knn_scale(means, 3)[:, None], 3, axis=1)
    return Gaussians.create(torch.tensor(means, dtype=torch.float32), torch.tensor(scales, dtype=torch.float32),
                            torch.tensor(random_quats(n, rng), dtype=torch.float32), 0.1,
                            torch.tensor(rng.uniform(0, 1, (n, 3)), dtype=torch.float32))


def _scene_center(cap: Capture) -> np.ndarray:
    return np.asarray(build_scene(SCENE, 0).object_center, dtype=np.float64)


def training_views(method: str, cap: Capture) -> list[TrainingView]:
    out = []
    for v, p in zip(cap.views, cap.priors, strict=True):
        image = torch.from_numpy(v.rgb.astype(np.float32) / 255.0)
        depth = mono = None
        if method == "pearson" or method == "lift-global-pearson":
            mono = torch.from_numpy(p.depth_global)
        elif method == "lift-mask-pearson":
            mono = torch.from_numpy(p.depth)
        elif method == "lift-sensor-mse":
            depth = torch.from_numpy(v.depth)
        elif method == "lift-mask-mse":
            depth = torch.from_numpy(p.depth)
        out.append(TrainingView(image, v.camera, v.T_world_camera, depth=depth, mono_depth=mono, name=f"train{v.view_id}"))
    return out


def train_config(method: str, steps: int) -> TrainConfig:
    cfg = TrainConfig(steps=steps)
    losses = cfg.losses
    losses.normal = 0.0
    losses.mask_bce = 0.0
    losses.depth_mode = "none" if method == "no-depth" else ("mse" if method.endswith("mse") else "pearson")
    losses.depth_weight = MSE_WEIGHT if losses.depth_mode == "mse" else PEARSON_WEIGHT
    cfg.camera_opt.enabled = False
    cfg.densify.warmup_steps = max(50, steps // 6)
    cfg.densify.every = max(25, steps // 20)
    cfg.densify.max_gaussians = 60_000
    return cfg


def heldout_views(cap: Capture, n: int, quick: bool, renderer: Renderer) -> tuple[list[TrainingView], list]:
    cam = cap.views[0].camera
    views, depths = [], []
    for i, T in enumerate(heldout_poses(_scene_center(cap), n)):
        gt = renderer.render(cam, T)
        views.append(TrainingView(torch.from_numpy(gt.color_f), cam, T, depth=torch.from_numpy(gt.depth),
                                  object_mask=torch.from_numpy(gt.object_mask.astype(np.float32)), name=f"held{i}"))
        depths.append(torch.from_numpy(gt.depth))
    return views, depths


def run_method(method: str, cap: Capture, steps: int, seed: int, held: list[TrainingView], held_depths: list,
               n_random: int, threads: int) -> dict:
    torch.manual_seed(seed)
    model = _init_gaussians(method, cap, n_random, seed)
    n0 = model.num_gaussians
    splat = SplatConfig(sh_degree=1, sh_increase_every=max(1, steps // 2), torch_threads=threads)
    trainer = Trainer(model, training_views(method, cap), train_config(method, steps), splat, seed=seed)
    t0 = time.perf_counter()
    trainer.train(steps)
    train_s = time.perf_counter() - t0
    metrics = evaluate(trainer.snapshot(), held, held_depths)
    return {"method": method, "seed": seed, "psnr": metrics["psnr"], "ssim": metrics["ssim"],
            "d_abs": metrics["d_abs"], "d_abs_o": metrics["d_abs_o"], "gaussians_initial": n0,
            "gaussians_final": trainer.model.num_gaussians, "train_s": train_s}


def summarise(runs: list[dict]) -> list[dict]:
    rows = []
    for m in METHODS:
        rs = [r for r in runs if r["method"] == m]
        if not rs:
            continue
        row: dict = {"method": m}
        for k in ("psnr", "ssim", "d_abs", "d_abs_o"):
            vals = np.array([r[k] for r in rs], dtype=float)
            row[k] = float(np.nanmean(vals))
            row[f"{k}_std"] = float(np.nanstd(vals))
        row["paper"] = PAPER[m]
        rows.append(row)
    return rows


def write_markdown(rows: list[dict], meta: dict, path) -> None:
    def fmt(v, d=2):
        return "-" if v is None else f"{v:.{d}f}"

    lines = [f"# Few-shot ablation, sim `{meta['scene']}` scene, {meta['views']} views", "",
             f"{meta['steps']} steps, seeds {meta['seeds']}, {meta['heldout']} held-out views, "
             f"{meta['image']} px, {meta['minutes']:.1f} min on {meta['threads']} CPU threads. "
             "Mean +- std over seeds. Paper: Blender bunny, 6 views (PSNR / SSIM / LPIPS; D-ABS where given).", "",
             "| method | PSNR | SSIM | D-ABS (m) | D-ABS-O (m) | paper PSNR | paper SSIM | paper D-ABS |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = r["paper"]
        lines.append(f"| {r['method']} | {r['psnr']:.2f} +- {r['psnr_std']:.2f} | {r['ssim']:.3f} +- {r['ssim_std']:.3f} "
                     f"| {r['d_abs']:.4f} +- {r['d_abs_std']:.4f} | {r['d_abs_o']:.4f} +- {r['d_abs_o_std']:.4f} "
                     f"| {fmt(p.get('psnr'))} | {fmt(p.get('ssim'))} | {fmt(p.get('d_abs'))} |")
    lines += ["", f"Per-view depth error of the priors (mean |aligned - truth|, m), seed {meta['seeds'][0]}, with the pixels the "
              "boundary correction relabelled or gave the sensor reading:", "",
              "| view | global | per-mask | object global | object per-mask | relabelled | sensor kept |",
              "|---|---|---|---|---|---|---|"]
    for e in meta["prior_errors"]:
        lines.append(f"| {e['view']} | {e['global']:.4f} | {e['per_mask']:.4f} | {e['object_global']:.4f} "
                     f"| {e['object_per_mask']:.4f} | {e['relabelled']} | {e['sensor_kept']} |")
    path.write_text("\n".join(lines) + "\n")


def write_plot(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["method"] for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    ax.bar(x - 0.2, [r["psnr"] for r in rows], 0.4, yerr=[r["psnr_std"] for r in rows], label="nbs-edge (sim)")
    ax.bar(x + 0.2, [r["paper"]["psnr"] or 0 for r in rows], 0.4, label="paper (Blender)", alpha=0.6)
    ax.set_title("PSNR (dB), held-out views")
    ax.legend()
    axes[1].bar(x, [r["ssim"] for r in rows], yerr=[r["ssim_std"] for r in rows])
    axes[1].set_title("SSIM")
    axes[2].bar(x - 0.2, [r["d_abs"] for r in rows], 0.4, yerr=[r["d_abs_std"] for r in rows], label="D-ABS")
    axes[2].bar(x + 0.2, [r["d_abs_o"] for r in rows], 0.4, yerr=[r["d_abs_o_std"] for r in rows], label="D-ABS-O")
    axes[2].set_title("depth error (m)")
    axes[2].legend()
    for a in axes:
        a.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller images, few steps, 1 seed, 8 held-out views")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--heldout", type=int, default=None)
    ap.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--name", default=None, help="results file stem (default fewshot / fewshot_quick)")
    args = ap.parse_args()
    threads = set_threads(args.threads)
    steps = args.steps or (150 if args.quick else 700)
    seeds = args.seeds or ([0] if args.quick else [0, 1, 2])
    n_held = args.heldout or (8 if args.quick else 34)
    console = Console()
    t_start = time.perf_counter()
    renderer = Renderer(build_scene(SCENE, 0))
    runs: list[dict] = []
    prior_errors: list[dict] = []
    with Progress(console=console, transient=False) as bar:
        task = bar.add_task("few-shot ablation", total=len(seeds) * len(args.methods))
        for seed in seeds:
            cap = capture(seed, args.quick, renderer)
            if seed == seeds[0]:
                prior_errors = depth_errors(cap)
            held, held_depths = heldout_views(cap, n_held, args.quick, renderer)
            n_random = len(_init_gaussians("lift-mask-pearson", cap, None, seed))
            for m in args.methods:
                r = run_method(m, cap, steps, seed, held, held_depths, n_random, threads)
                runs.append(r)
                bar.console.print(f"seed {seed} {m:20s} PSNR {r['psnr']:.2f}  SSIM {r['ssim']:.3f}  "
                                  f"D-ABS {r['d_abs']:.4f}  D-ABS-O {r['d_abs_o']:.4f}  ({r['train_s']:.0f} s)")
                bar.advance(task)
    minutes = (time.perf_counter() - t_start) / 60
    rows = summarise(runs)
    cam = camera(args.quick)
    meta = {"scene": SCENE, "views": VIEWS, "steps": steps, "seeds": seeds, "heldout": n_held,
            "image": f"{cam.width}x{cam.height}", "minutes": minutes, "threads": threads, "prior_errors": prior_errors}
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    name = args.name or ("fewshot_quick" if args.quick else "fewshot")
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps({**meta, "rows": rows, "runs": runs}, indent=2) + "\n")
    write_markdown(rows, meta, RESULTS_DIR / f"{name}.md")
    write_plot(rows, RESULTS_DIR / f"{name}.png")
    best = {r["method"]: r for r in rows}
    lowest = min(rows, key=lambda r: r["d_abs_o"])["method"]
    for m, paper_gain in (("lift-mask-pearson", 4.55), ("lift-mask-mse", 4.67)):
        if "no-depth" in best and m in best:
            gain = best[m]["psnr"] - best["no-depth"]["psnr"]
            console.print(f"{m} vs no-depth: [bold]{gain:+.2f} dB[/] PSNR (paper {paper_gain:+.2f} dB)")
    console.print(f"lowest D-ABS-O: {lowest}")
    console.print(f"{minutes:.1f} min; wrote {RESULTS_DIR / name}.{{json,md,png}}")


if __name__ == "__main__":
    main()
