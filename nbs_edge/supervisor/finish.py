"""The end of a run: final checkpoint, exports (PLY, cameras.json), held-out evaluation, metrics.json,
the figures and the one-page report, and the final model in the session recording."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nbs_edge.splat.metrics import evaluate
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor import exports, figures, report, turntable, visuals
from nbs_edge.supervisor.acquisition import Acquisition
from nbs_edge.supervisor.geometry_report import surface_figures
from nbs_edge.supervisor.state import RunState
from nbs_edge.supervisor.touch_figures import write_touch_report

RENDER_ROWS = 4  # held-out views in renders_vs_gt.png
UNCERTAINTY_ROWS = 3


async def evaluate_heldout(run: RunState) -> dict[str, Any] | None:
    """Held-out metrics of the current model (None on a rig without held-out views)."""
    if run.trainer is None:
        return None
    views = await asyncio.to_thread(run.heldout_views)
    if not views:
        return None
    snapshot = await run.between_steps(run.trainer.snapshot)
    return await asyncio.to_thread(evaluate, snapshot, views, None, None, run.trainer.backend)


async def finish(run: RunState, acq: Acquisition, heldout_psnr: Sequence[tuple[int, float]] = ()) -> dict[str, Any]:
    """Checkpoint (marked finished), export, evaluate, write metrics, figures and report; returns the metrics.

    ``heldout_psnr``: (step, PSNR) of the cheap evaluations during training (the monitor's)."""
    assert run.trainer is not None
    run.finished = True
    await asyncio.to_thread(run.checkpoint)
    await asyncio.to_thread(write_exports, run)
    final = await evaluate_heldout(run)
    metrics = run_metrics(run, final)
    figures.write_metrics(run.paths.metrics, metrics)
    await asyncio.to_thread(write_figures, run, acq, heldout_psnr)
    await asyncio.to_thread(report.write_report, run.paths, metrics, run.cfg)
    if run.writer is not None and not run.writer.closed:
        run.writer.write_json("/metrics/final", {k: v for k, v in metrics.items() if k != "per_view"},
                              time.monotonic_ns(), schema_name="nbs.FinalMetrics")
        await asyncio.to_thread(record_final_model, run)
    return metrics


def write_exports(run: RunState) -> None:
    """model.ply at the trained SH degree, cameras.json and images/ of the image views (the poses the model
    was trained with; depth-only touch views have no image)."""
    trainer = run.trainer
    assert trainer is not None
    model = trainer.snapshot()
    exports.write_model(model, run.paths.ply, trainer.active_sh_degree())
    rows = [i for i, v in enumerate(trainer.views) if v.image is not None]
    exports.write_cameras([trainer.views[i] for i in rows], [trainer.refined_pose(i) for i in rows], run.paths.root)


def record_final_model(run: RunState) -> None:
    """The final splat, the views as frusta, and model.ply as an attachment, in the session recording."""
    assert run.trainer is not None and run.writer is not None
    t = time.monotonic_ns()
    visuals.publish_splat(run.writer, run.trainer.snapshot(), t)
    visuals.publish_views(run.writer, list(run.trainer.views), t)
    run.writer.write_attachment("model.ply", "application/octet-stream", run.paths.ply.read_bytes(), t)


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


# --------------------------------------------------------------------------- figures


def write_figures(run: RunState, acq: Acquisition, heldout_psnr: Sequence[tuple[int, float]] = ()) -> None:
    """The report folder's PNGs and turntable GIF (blocking)."""
    assert run.trainer is not None
    r, stats = run.paths.report, run.stats
    r.mkdir(parents=True, exist_ok=True)
    model = run.trainer.snapshot()
    sh = run.trainer.active_sh_degree()
    heldout = run.heldout_views()
    views = list(run.trainer.views)
    if stats.history:
        figures.plot_training_curves(stats.history, stats.view_steps, r / "training_curves.png")
    _heldout_psnr_figure(run, heldout_psnr, r / "heldout_psnr.png")
    cam = run.rig.camera.intrinsics
    fov = (2 * math.atan2(cam.width / 2, cam.fx), 2 * math.atan2(cam.height / 2, cam.fy))
    figures.plot_views_on_sphere(
        run.cfg.scene.object_center, np.array([v.T_world_camera for v in views if v.name.startswith("init")]),
        np.array([v.T_world_camera for v in views if not v.name.startswith("init")]),
        np.array(stats.candidate_positions).reshape(-1, 3), r / "views_on_sphere.png", fov,
        [v.T_world_camera for v in heldout])
    rows = render_rows(model, heldout[:RENDER_ROWS], sh, run.trainer.backend)
    if rows:
        figures.plot_renders_vs_truth(rows, r / "renders_vs_gt.png")
    _uncertainty_figure(run, acq, model, views, sh, r / "uncertainty.png")
    if acq.rounds:
        images = {v.name: v.image.numpy() for v in views}
        figures.plot_selection_scores(acq.rounds, images, r / "selection_scores.png")
    turntable.write_turntable(model, turntable.turntable_poses(run.cfg.scene.object_center, heldout or views),
                              heldout[0].camera if heldout else cam, sh, run.trainer.backend, r / "turntable.gif")
    write_touch_report(run, r)


def render_rows(model: Any, views: Sequence[TrainingView], sh_degree: int, backend: str) -> list[figures.RenderRow]:
    """Renders of ``views`` against their truth (colour, depth in metres, PSNR) for the report's grid."""
    from nbs_edge.splat.metrics import psnr

    rows = []
    with torch.no_grad():
        for v in views:
            out = model.render(v.raster_camera, sh_degree, extras=False, backend=backend)
            rgb = out.color[..., :3].clamp(0, 1)
            rows.append(figures.RenderRow(
                v.name, rgb.numpy(), v.image.numpy(), out.depth_normalized.numpy(),
                None if v.depth is None else v.depth.numpy(), psnr(rgb, v.image),
                None if v.object_mask is None else v.object_mask.numpy() > 0.5))
    return rows


def _heldout_psnr_figure(run: RunState, history: Sequence[tuple[int, float]], path: Path) -> None:
    init, stats = run.stats.initial_eval, run.stats
    initial = (run.cfg.supervisor.select_every, init["psnr"]) if init else None  # taken at the first selection
    final_psnr = None
    if run.paths.metrics.is_file():
        import json

        final_psnr = json.loads(run.paths.metrics.read_text()).get("psnr")
    final = (run.trainer.step_count, final_psnr) if final_psnr is not None and run.trainer is not None else None
    if history or initial or final:
        figures.plot_heldout_psnr(list(history), stats.view_steps, path, initial, final)


def _uncertainty_figure(run: RunState, acq: Acquisition, model: Any, views: list[TrainingView], sh: int,
                        path: Path) -> None:
    from nbs_edge.fisher.params import GaussianParams
    from nbs_edge.fisher.scoring import ScoreWeights
    from nbs_edge.fisher.uncertainty import uncertainty_map

    h_train = acq.selector.h_train(model, views, sh)
    if h_train is None:
        return
    targets = run.heldout_views()[:UNCERTAINTY_ROWS] or views[:UNCERTAINTY_ROWS]
    rows = []
    for v in targets:
        u = uncertainty_map(GaussianParams.from_model(model, v.raster_camera, sh), h_train, v.raster_camera,
                            ScoreWeights.from_config(run.cfg.fisher), run.cfg.fisher.lambda_).numpy()
        rows.append(figures.UncertaintyRow(v.name, v.image.numpy(), u, _object_region(model, v, sh, run)))
    figures.plot_uncertainty(rows, path)


def _object_region(model: Any, view: TrainingView, sh: int, run: RunState) -> np.ndarray | None:
    """The object's pixels of a view: its mask when it has one, else where the model's object channel says so."""
    if view.object_mask is not None:
        return view.object_mask.numpy() > 0.5
    if model.num_extras == 0:
        return None
    with torch.no_grad():
        out = model.render(view.raster_camera, sh, extras=True, backend=run.trainer.backend if run.trainer else "auto")
    return (out.color[..., 3] > 0.0).numpy() if out.color.shape[-1] > 3 else None
