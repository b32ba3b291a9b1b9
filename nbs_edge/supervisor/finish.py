"""The end of a run: final checkpoint, PLY, held-out evaluation, metrics.json and the figures."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nbs_edge.splat.metrics import evaluate
from nbs_edge.supervisor import figures
from nbs_edge.supervisor.acquisition import Acquisition
from nbs_edge.supervisor.geometry_report import surface_figures
from nbs_edge.supervisor.state import RunState


async def evaluate_heldout(run: RunState) -> dict[str, Any] | None:
    """Held-out metrics of the current model (None on a rig without held-out views)."""
    if run.trainer is None:
        return None
    views = await asyncio.to_thread(run.heldout_views)
    if not views:
        return None
    snapshot = await run.between_steps(run.trainer.snapshot)
    return await asyncio.to_thread(evaluate, snapshot, views, None, None, run.trainer.backend)


async def finish(run: RunState, acq: Acquisition) -> dict[str, Any]:
    """Checkpoint (marked finished), export, evaluate, write metrics and figures; returns the metrics."""
    assert run.trainer is not None
    run.finished = True
    await asyncio.to_thread(run.checkpoint)
    await asyncio.to_thread(run.trainer.export_ply, run.paths.ply)
    final = await evaluate_heldout(run)
    metrics = run_metrics(run, final)
    figures.write_metrics(run.paths.metrics, metrics)
    await asyncio.to_thread(write_figures, run, acq)
    if run.writer is not None:
        run.writer.write_json("/metrics", {k: v for k, v in metrics.items() if k != "per_view"},
                              time.monotonic_ns(), schema_name="nbs.Metrics")
    return metrics


def run_metrics(run: RunState, final: dict[str, Any] | None) -> dict[str, Any]:
    assert run.trainer is not None
    f, init, stats = final or {}, run.stats.initial_eval or {}, run.stats
    return {
        "psnr": f.get("psnr", math.nan), "ssim": f.get("ssim", math.nan),
        "d_abs": f.get("d_abs", math.nan), "d_abs_o": f.get("d_abs_o", math.nan),
        "lpips": f.get("lpips", "skipped"),
        "initial_psnr": init.get("psnr", math.nan), "initial_ssim": init.get("ssim", math.nan),
        "views": len(run.trainer.views), "steps": run.trainer.step_count,
        "gaussians": run.trainer.model.num_gaussians, "view_steps": stats.view_steps,
        "selection_s": stats.selection_s, "strategy": run.cfg.fisher.strategy,
        "heldout_views": f.get("views", 0),
        "overruns": len(run.events.of_kind("overrun")), "fallbacks": len(run.events.of_kind("fallback")),
        "steps_per_s_during_acquisition": _rate_during_acquisition(run),
        "pose_error_max_m": max((p.get("camera_error_m", 0.0) for p in stats.pose_errors), default=math.nan),
        "depth_mode": run.cfg.train.losses.depth_mode, "floater_decay": run.cfg.train.losses.floater_decay,
        **surface_figures(run),
    }


def _rate_during_acquisition(run: RunState) -> float:
    w = run.stats.acquisition_windows
    steps = sum(s1 - s0 for _, _, s0, s1 in w)
    secs = sum(t1 - t0 for t0, t1, _, _ in w)
    return steps / secs if secs > 0 else math.nan


def write_figures(run: RunState, acq: Acquisition) -> None:
    """The report folder's PNGs (blocking)."""
    r, stats = run.paths.report, run.stats
    if stats.history:
        figures.plot_training_curves(stats.history, stats.view_steps, r / "training_curves.png")
    figures.plot_views_on_sphere(run.cfg.scene.object_center, np.array(stats.initial_positions).reshape(-1, 3),
                                 np.array(stats.chosen_positions).reshape(-1, 3),
                                 np.array(stats.candidate_positions).reshape(-1, 3), r / "views_on_sphere.png")
    assert run.trainer is not None
    heldout = run.heldout_views()
    model = run.trainer.snapshot()
    rows, titles = [], []
    with torch.no_grad():
        for v in heldout[:4]:
            out = model.render(v.raster_camera, extras=False, backend=run.trainer.backend)
            rows.append([out.color[..., :3].clamp(0, 1).numpy(), v.image.numpy(), out.depth_normalized.numpy(),
                         v.depth.numpy()])
            titles.append(v.name)
    if rows:
        figures.plot_image_grid(rows, titles, r / "renders_vs_gt.png",
                                ["render", "ground truth", "depth (render)", "depth (truth)"])
    _uncertainty_figure(run, acq, r / "uncertainty.png")


def _uncertainty_figure(run: RunState, acq: Acquisition, path: Path) -> None:
    from nbs_edge.fisher.params import GaussianParams
    from nbs_edge.fisher.scoring import ScoreWeights
    from nbs_edge.fisher.uncertainty import uncertainty_map

    assert run.trainer is not None
    model = run.trainer.snapshot()
    views = list(run.trainer.views)
    sh = run.trainer.active_sh_degree()
    h_train = acq.selector.h_train(model, views, sh)
    if h_train is None:
        return
    targets = run.heldout_views()[:3] or views[:3]
    maps = [uncertainty_map(GaussianParams.from_model(model, v.raster_camera, sh), h_train, v.raster_camera,
                            ScoreWeights.from_config(run.cfg.fisher), run.cfg.fisher.lambda_).numpy()
            for v in targets]
    figures.plot_image_grid([[np.log10(m + 1e-12) for m in maps]], ["uncertainty (log10)"], path)
