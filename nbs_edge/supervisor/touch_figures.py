"""The report's touch part (a run that made touches): where they went, and what they did to the object's depth.

- ``report/touches.png``: the object (its true surface on a twin, else the model's object Gaussians), the
  camera views (initial, chosen) and the touches (numbered, with their normals), from the side and above.
- ``report/touch_depth_error.png``: object depth-error maps of held-out views (twins) before the touch
  phase and after the run, their difference, the touches that view sees marked.
- ``report/touches.json``: the touches (step, contact centre, normal) and the held-out D-ABS-O before and
  after them, the surface error where the true surface is known.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nbs_edge.splat.model import Gaussians  # noqa: E402
from nbs_edge.supervisor.state import RunState  # noqa: E402
from nbs_edge.touch.candidates import object_surface  # noqa: E402
from nbs_edge.touch.evaluation import object_depth_error, project, surface_error  # noqa: E402

MAX_SURFACE_POINTS = 4000
ERROR_VIEWS = 3


def write_touch_report(run: RunState, folder: Path) -> list[Path]:
    """The touch figures and touches.json in ``folder`` (nothing for a run without touches); blocking."""
    if run.trainer is None or not run.stats.touch_points:
        return []
    model = run.trainer.snapshot()
    truth = run.rig.truth.touch_truth()
    surface = truth.object_points if truth is not None and len(truth.object_points) else \
        object_surface(model, run.cfg.touch.min_opacity).points
    written = [plot_touches(run, surface, folder / "touches.png")]
    summary = {"touch_steps": run.stats.touch_steps, "touch_points": run.stats.touch_points,
               "touch_normals": run.stats.touch_normals, "selection_s": run.stats.touch_selection_s}
    heldout = run.heldout_views()
    if heldout and run.pre_touch_model is not None:
        path, before, after = plot_depth_errors(run, run.pre_touch_model, model, folder / "touch_depth_error.png")
        written.append(path)
        summary.update(d_abs_o_before=before, d_abs_o_after=after)
    if truth is not None and len(truth.object_points):
        summary["surface_err_m"] = {"after": surface_error(model, truth.object_points)}
        if run.pre_touch_model is not None:
            summary["surface_err_m"]["before"] = surface_error(run.pre_touch_model, truth.object_points)
    (folder / "touches.json").write_text(json.dumps(_finite(summary), indent=2))
    written.append(folder / "touches.json")
    return written


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def plot_touches(run: RunState, surface: np.ndarray, path: Path) -> Path:
    """Object points [N, 3], views and touches, side (x-z) and top (x-y) projections."""
    stats = run.stats
    rng = np.random.default_rng(0)
    pts = surface if len(surface) <= MAX_SURFACE_POINTS else surface[rng.choice(len(surface), MAX_SURFACE_POINTS,
                                                                                replace=False)]
    touches, normals = np.asarray(stats.touch_points).reshape(-1, 3), np.asarray(stats.touch_normals).reshape(-1, 3)
    initial = np.asarray(stats.initial_positions).reshape(-1, 3)
    chosen = np.asarray(stats.chosen_positions).reshape(-1, 3)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (a, b), name in zip(axes, ((0, 2), (0, 1)), ("side (x-z)", "top (x-y)"), strict=True):
        ax.scatter(pts[:, a], pts[:, b], s=1, c="0.75", label="object surface")
        if len(initial):
            ax.scatter(initial[:, a], initial[:, b], s=25, c="tab:blue", marker="^", label="initial views")
        if len(chosen):
            ax.scatter(chosen[:, a], chosen[:, b], s=30, c="tab:red", marker="^", label="chosen views")
        ax.scatter(touches[:, a], touches[:, b], s=60, c="tab:orange", marker="*", edgecolors="k", linewidths=0.5,
                   label="touches", zorder=3)
        scale = 0.03
        ax.quiver(touches[:, a], touches[:, b], normals[:, a], normals[:, b], color="tab:orange", angles="xy",
                  scale_units="xy", scale=1 / scale, width=0.004, zorder=3)
        for i, p in enumerate(touches):
            ax.annotate(str(i + 1), (p[a], p[b]), fontsize=8, xytext=(3, 3), textcoords="offset points")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(title=name, xlabel="xyz"[a] + " (m)", ylabel="xyz"[b] + " (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle(f"{len(touches)} touches ({run.cfg.touch.strategy}) on the object, with the camera views")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_depth_errors(run: RunState, before: Gaussians, after: Gaussians, path: Path) -> tuple[Path, float, float]:
    """Error maps before / after / difference for the first held-out views; (path, D-ABS-O before, after)
    over every held-out view."""
    views = run.heldout_views()
    backend = run.trainer.backend if run.trainer is not None else "auto"
    maps = [(object_depth_error(before, v, backend), object_depth_error(after, v, backend)) for v in views]
    mean = lambda ms: float(np.nanmean(np.concatenate([m[np.isfinite(m)] for m in ms]))) if any(  # noqa: E731
        np.isfinite(m).any() for m in ms) else math.nan
    d_before, d_after = mean([m[0] for m in maps]), mean([m[1] for m in maps])
    shown = sorted(range(len(views)), key=lambda i: -np.isfinite(maps[i][0]).sum())[:ERROR_VIEWS]
    touches = np.asarray(run.stats.touch_points).reshape(-1, 3)
    fig, axes = plt.subplots(len(shown), 3, figsize=(10, 3.0 * len(shown)), squeeze=False)
    for row, i in enumerate(shown):
        e0, e1 = maps[i]
        vmax = float(np.nanpercentile(np.concatenate([e0[np.isfinite(e0)], e1[np.isfinite(e1)]]), 98)) \
            if np.isfinite(e0).any() else 1.0
        diff = e1 - e0
        lim = float(np.nanmax(np.abs(diff))) if np.isfinite(diff).any() else 1.0
        panels = [(e0, "viridis", 0, vmax, f"before touches, D-ABS-O {np.nanmean(e0) * 1e3:.1f} mm"),
                  (e1, "viridis", 0, vmax, f"after, {np.nanmean(e1) * 1e3:.1f} mm"),
                  (diff, "coolwarm", -lim, lim, "after - before")]
        uv, seen = project(views[i], touches)
        for ax, (img, cmap, lo, hi, title) in zip(axes[row], panels, strict=True):
            im = ax.imshow(img, cmap=cmap, vmin=lo, vmax=hi)
            ax.scatter(uv[seen, 0] - 0.5, uv[seen, 1] - 0.5, s=30, facecolors="none", edgecolors="tab:red")
            ax.set_title(f"{views[i].name}: {title}", fontsize=8)
            ax.axis("off")
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="m")
    fig.suptitle(f"object depth error, {len(views)} held-out views: {d_before * 1e3:.2f} mm before the touches, "
                 f"{d_after * 1e3:.2f} mm after (circles: touches in view)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path, d_before, d_after
