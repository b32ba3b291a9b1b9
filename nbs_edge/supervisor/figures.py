"""Figures of a run (PNG) that a reader understands without the code: renders against truth on one
depth scale in metres with colourbars and error maps, uncertainty on the object with a colourbar and
over the image, the candidates' scores next to the view chosen, held-out PSNR over the steps, the
views around the object as frusta on equal axes, training curves; and metrics.json writing.

Each ``*_figure`` builds a matplotlib Figure (tests look inside it); ``plot_*`` builds and saves one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

DEPTH_CMAP = "turbo"
ERROR_CMAP = "magma"
UNCERTAINTY_CMAP = "inferno"


def write_metrics(path: Path, metrics: dict[str, Any]) -> Path:
    """Write metrics as pretty JSON (non-finite floats as null)."""

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (float, np.floating)):
            return float(v) if math.isfinite(float(v)) else None
        if isinstance(v, np.integer):
            return int(v)
        return v

    path.write_text(json.dumps(clean(metrics), indent=2, sort_keys=True))
    return path


def _save(fig: Figure, path: Path, dpi: int = 110) -> Path:
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- training curves


def plot_training_curves(history: Sequence[dict[str, float]], view_steps: Sequence[int], path: Path) -> Path:
    """Loss (log scale) and Gaussian count against step; vertical lines where views were added.

    history: dicts with at least ``step`` and ``loss``; optional ``gaussians``.
    """
    steps = np.array([h["step"] for h in history])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].semilogy(steps, [max(h["loss"], 1e-8) for h in history], lw=1)
    axes[0].set(xlabel="training step", ylabel="training loss", title="loss (red lines: a view was added)")
    if any("gaussians" in h for h in history):
        axes[1].plot(steps, [h.get("gaussians", np.nan) for h in history], lw=1, color="tab:green")
    axes[1].set(xlabel="training step", ylabel="Gaussians", title="model size")
    for ax in axes:
        for s in view_steps:
            ax.axvline(s, color="tab:red", lw=0.8, alpha=0.6)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def heldout_psnr_figure(history: Sequence[tuple[int, float]], view_steps: Sequence[int],
                        initial: tuple[int, float] | None = None, final: tuple[int, float] | None = None) -> Figure:
    """Held-out PSNR (dB) against step: the cheap evaluations during training (a few views), the first
    selection point's and the final evaluation (all held-out views) as markers; views added as lines."""
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    if history:
        s, p = zip(*history, strict=True)
        ax.plot(s, p, "o-", ms=3, lw=1, label="during training (few held-out views)")
    if initial is not None and math.isfinite(initial[1]):
        ax.plot(*initial, "s", color="tab:orange", ms=7, label=f"before the first selection: {initial[1]:.2f} dB")
    if final is not None and math.isfinite(final[1]):
        ax.plot(*final, "*", color="tab:red", ms=12, label=f"final (all held-out views): {final[1]:.2f} dB")
    for vs in view_steps:
        ax.axvline(vs, color="tab:red", lw=0.8, alpha=0.5)
    ax.set(xlabel="training step", ylabel="held-out PSNR (dB)", title="held-out PSNR over training")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig


def plot_heldout_psnr(history: Sequence[tuple[int, float]], view_steps: Sequence[int], path: Path,
                      initial: tuple[int, float] | None = None, final: tuple[int, float] | None = None) -> Path:
    return _save(heldout_psnr_figure(history, view_steps, initial, final), path)


# --------------------------------------------------------------------------- renders against truth


@dataclass(frozen=True)
class RenderRow:
    """One held-out view: the render and the truth (RGB float [0, 1] [H, W, 3], depth metres [H, W], 0 =
    no reading), its PSNR and optional object mask [H, W] bool."""

    name: str
    render_rgb: np.ndarray
    truth_rgb: np.ndarray
    render_depth: np.ndarray
    truth_depth: np.ndarray | None
    psnr: float
    object_mask: np.ndarray | None = None
    extra: dict[str, float] = field(default_factory=dict)  # more per-view figures for the title (D-ABS, ...)


def depth_range(depths: Sequence[np.ndarray | None], lo_pct: float = 1.0, hi_pct: float = 99.0) -> tuple[float, float]:
    """One (min, max) in metres for every depth panel: percentiles of the valid (> 0, finite) pixels."""
    valid = [d[np.isfinite(d) & (d > 0)] for d in depths if d is not None]
    vals = np.concatenate(valid) if valid else np.zeros(0)
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(vals, [lo_pct, hi_pct]))
    return (lo, hi) if hi > lo else (lo, lo + 1e-3)


def color_error(render: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-pixel mean absolute RGB error [H, W] in [0, 1]."""
    return np.abs(np.asarray(render, float) - np.asarray(truth, float)).mean(axis=-1)


def depth_error(render: np.ndarray, truth: np.ndarray | None) -> np.ndarray:
    """|render - truth| in metres [H, W]; NaN where the truth has no reading."""
    if truth is None:
        return np.full(np.shape(render), np.nan)
    err = np.abs(np.asarray(render, float) - np.asarray(truth, float))
    return np.where(np.asarray(truth) > 0, err, np.nan)


# A column of the renders-vs-truth grid: title, the image of a row, and how it is drawn ("rgb", "depth",
# "color_error", "depth_error"): the panels of one kind share a colour scale and get a colourbar.
Column = tuple[str, Callable[[RenderRow], np.ndarray], str]
RENDER_COLUMNS: list[Column] = [
    ("render", lambda r: r.render_rgb, "rgb"),
    ("ground truth", lambda r: r.truth_rgb, "rgb"),
    ("colour error |render - truth|", lambda r: color_error(r.render_rgb, r.truth_rgb), "color_error"),
    ("depth: render (m)", lambda r: r.render_depth, "depth"),
    ("depth: truth (m)", lambda r: r.truth_depth if r.truth_depth is not None else np.zeros_like(r.render_depth),
     "depth"),
    ("depth error (m)", lambda r: depth_error(r.render_depth, r.truth_depth), "depth_error"),
]


def _valid_both(r: RenderRow) -> np.ndarray:
    """Pixels where the render has depth and the truth (if any) has a reading."""
    ok = np.isfinite(r.render_depth) & (r.render_depth > 0)
    return ok if r.truth_depth is None else ok & np.isfinite(r.truth_depth) & (r.truth_depth > 0)


def renders_vs_truth_figure(rows: Sequence[RenderRow], columns: Sequence[Column] = tuple(RENDER_COLUMNS)) -> Figure:
    """The grid of held-out views (rows) by ``columns``; per-view PSNR in the row titles; one colour scale
    per kind (depth in metres on :func:`depth_range` of the pixels both depths cover) and one colourbar per
    kind under its columns."""
    both = [_valid_both(r) for r in rows]
    drange = depth_range([np.where(m, r.render_depth, 0) for r, m in zip(rows, both, strict=True)]
                         + [np.where(m, r.truth_depth, 0) for r, m in zip(rows, both, strict=True)
                            if r.truth_depth is not None])
    cerr_max = max([float(np.nanpercentile(color_error(r.render_rgb, r.truth_rgb), 99)) for r in rows] + [1e-6])
    derr = [np.where(m, depth_error(r.render_depth, r.truth_depth), np.nan) for r, m in zip(rows, both, strict=True)]
    derr_max = max([float(np.nanpercentile(d, 95)) for d in derr if np.isfinite(d).any()] + [1e-6])
    scales = {"depth": (DEPTH_CMAP, *drange), "color_error": (ERROR_CMAP, 0.0, cerr_max),
              "depth_error": (ERROR_CMAP, 0.0, derr_max)}
    labels = {"depth": "depth (m)", "color_error": "mean |RGB error| (0..1)", "depth_error": "|depth error| (m)"}
    n_rows, n_cols = len(rows), len(columns)
    fig = plt.figure(figsize=(2.3 * n_cols, 1.9 * n_rows + 0.9))
    grid = fig.add_gridspec(n_rows + 1, n_cols, height_ratios=[1.0] * n_rows + [0.07], hspace=0.25, wspace=0.08,
                            left=0.07, right=0.99, top=0.94, bottom=0.09)
    shown: dict[str, tuple[Any, list[int]]] = {}
    for i, row in enumerate(rows):
        for j, (title, get, kind) in enumerate(columns):
            ax = fig.add_subplot(grid[i, j])
            ax.set_xticks([])
            ax.set_yticks([])
            img = np.asarray(get(row))
            if kind == "rgb":
                ax.imshow(np.clip(img, 0, 1))
            else:
                cmap, vmin, vmax = scales[kind]
                shown_img = np.where(img > 0, img, np.nan) if kind == "depth" else img
                im = ax.imshow(shown_img, cmap=cmap, vmin=vmin, vmax=vmax)
                cols = shown.setdefault(kind, (im, []))[1]
                if j not in cols:
                    cols.append(j)
            if i == 0:
                ax.set_title(title, fontsize=8)
            if j == 0:
                extra = "".join(f", {k} {v:.3g}" for k, v in row.extra.items())
                ax.set_ylabel(f"{row.name}\nPSNR {row.psnr:.2f} dB{extra}", fontsize=7)
    for kind, (im, cols) in shown.items():
        cax = fig.add_subplot(grid[n_rows, min(cols):max(cols) + 1])
        cb = fig.colorbar(im, cax=cax, orientation="horizontal")
        cb.set_label(labels[kind], fontsize=7)
        cb.ax.tick_params(labelsize=6)
    return fig


def plot_renders_vs_truth(rows: Sequence[RenderRow], path: Path, columns: Sequence[Column] = tuple(RENDER_COLUMNS)) -> Path:
    return _save(renders_vs_truth_figure(rows, columns), path, dpi=100)


# --------------------------------------------------------------------------- uncertainty


@dataclass(frozen=True)
class UncertaintyRow:
    """FisherRF uncertainty of one view: per-pixel map [H, W] (>= 0), the image [H, W, 3] and the object
    region [H, W] bool (None: the whole image)."""

    name: str
    image: np.ndarray
    uncertainty: np.ndarray
    object_mask: np.ndarray | None


def log_uncertainty(u: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """log10 of the uncertainty, NaN outside ``mask`` (and where it is 0)."""
    u = np.asarray(u, dtype=float)
    out = np.where(u > 0, np.log10(np.maximum(u, 1e-300)), np.nan)
    return out if mask is None else np.where(mask, out, np.nan)


def uncertainty_figure(rows: Sequence[UncertaintyRow]) -> Figure:
    """Per view: the image, the uncertainty over it restricted to the object, and the whole map; one
    log10 colour scale (from the object pixels) with a colourbar."""
    on_object = [log_uncertainty(r.uncertainty, r.object_mask) for r in rows]
    finite = np.concatenate([v[np.isfinite(v)] for v in on_object] + [np.zeros(0)])
    if finite.size == 0:
        finite = np.concatenate([log_uncertainty(r.uncertainty).ravel() for r in rows])
        finite = finite[np.isfinite(finite)]
    vmin, vmax = (float(np.percentile(finite, 2)), float(np.percentile(finite, 98))) if finite.size else (0.0, 1.0)
    vmax = vmax if vmax > vmin else vmin + 1.0
    n = len(rows)
    fig = plt.figure(figsize=(7.8, 2.2 * n + 0.9))
    grid = fig.add_gridspec(n + 1, 3, height_ratios=[1.0] * n + [0.07], hspace=0.25, wspace=0.06, left=0.06,
                            right=0.99, top=0.93, bottom=0.09)
    im = None
    for i, (row, obj) in enumerate(zip(rows, on_object, strict=True)):
        a, b, c = (fig.add_subplot(grid[i, j]) for j in range(3))
        for ax in (a, b, c):
            ax.set_xticks([])
            ax.set_yticks([])
        a.imshow(np.clip(row.image, 0, 1))
        a.set_ylabel(row.name, fontsize=7)
        b.imshow(np.clip(row.image, 0, 1) * 0.55 + 0.2)
        im = b.imshow(obj, cmap=UNCERTAINTY_CMAP, vmin=vmin, vmax=vmax, alpha=0.85)
        c.imshow(log_uncertainty(row.uncertainty), cmap=UNCERTAINTY_CMAP, vmin=vmin, vmax=vmax)
        if i == 0:
            a.set_title("view", fontsize=8)
            b.set_title("uncertainty on the object" if row.object_mask is not None else "uncertainty over the image",
                        fontsize=8)
            c.set_title("uncertainty, whole image", fontsize=8)
    if im is not None:
        cb = fig.colorbar(im, cax=fig.add_subplot(grid[n, 1:]), orientation="horizontal")
        cb.set_label("log10 FisherRF uncertainty per pixel (higher: less known)", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    return fig


def plot_uncertainty(rows: Sequence[UncertaintyRow], path: Path) -> Path:
    return _save(uncertainty_figure(rows), path, dpi=100)


def selection_scores_figure(rounds: Sequence[Any], images: dict[str, np.ndarray]) -> Figure:
    """Per selection round: every candidate's score as a bar (the one taken in red; unscored ones as
    grey ticks) and, next to it, the view it gave. ``rounds``: :class:`~.visuals.RoundRecord`."""
    fig, axes = plt.subplots(len(rounds), 2, figsize=(8.0, 2.3 * len(rounds)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1.0]})
    for i, rec in enumerate(rounds):
        bar_ax, img_ax = axes[i]
        scores = np.asarray(rec.scores, dtype=float)
        x = np.arange(len(scores))
        ok = np.isfinite(scores)
        colors = ["tab:red" if k == rec.chosen else "tab:blue" for k in x[ok]]
        bar_ax.bar(x[ok], scores[ok], color=colors)
        if (~ok).any():
            bar_ax.plot(x[~ok], np.zeros((~ok).sum()), "|", color="0.6", ms=8, label="not scored (budget)")
            bar_ax.legend(fontsize=6, loc="upper right")
        bar_ax.set(xlabel="candidate", ylabel="score (information gain)", xticks=x)
        bar_ax.tick_params(labelsize=6)
        bar_ax.set_title(f"round {rec.round + 1} ({rec.strategy}): candidate {rec.chosen} taken", fontsize=8)
        bar_ax.grid(alpha=0.3, axis="y")
        img_ax.set_xticks([])
        img_ax.set_yticks([])
        if rec.view_name in images:
            img_ax.imshow(np.clip(images[rec.view_name], 0, 1))
        img_ax.set_title(f"the view taken: {rec.view_name}", fontsize=8)
    fig.tight_layout()
    return fig


def plot_selection_scores(rounds: Sequence[Any], images: dict[str, np.ndarray], path: Path) -> Path:
    return _save(selection_scores_figure(rounds, images), path, dpi=100)


# --------------------------------------------------------------------------- views around the object


def frustum_segments(T_world_camera: np.ndarray, fov_x: float, fov_y: float, depth: float) -> np.ndarray:
    """[8, 2, 3] line segments of a camera frustum (centre to the four image corners, and the rectangle)."""
    tx, ty = math.tan(fov_x / 2) * depth, math.tan(fov_y / 2) * depth
    cam = np.array([[0, 0, 0], [-tx, -ty, depth], [tx, -ty, depth], [tx, ty, depth], [-tx, ty, depth]], float)
    T = np.asarray(T_world_camera, float)
    p = cam @ T[:3, :3].T + T[:3, 3]
    edges = [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1)]
    return np.stack([[p[a], p[b]] for a, b in edges])


def equal_limits(points: np.ndarray, margin: float = 0.05) -> tuple[np.ndarray, float]:
    """(centre [3], half side): a cube holding every point [M, 3], for equal axes."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2, float((hi - lo).max()) / 2 + margin


def views_on_sphere_figure(center: Sequence[float], initial: Sequence[np.ndarray], chosen: Sequence[np.ndarray],
                           candidates: np.ndarray | None, fov: tuple[float, float] = (1.0, 0.8),
                           heldout: Sequence[np.ndarray] = ()) -> Figure:
    """Camera poses T_world_camera around the object as frusta: initial (blue), chosen (red, numbered in
    order), held-out (grey); candidate positions [M, 3] as grey dots; equal axes in metres."""
    c = np.asarray(center, dtype=float)
    fig = plt.figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot(111, projection="3d")
    pts = [c[None]]
    poses = [*initial, *chosen, *heldout]
    depth = 0.25 * float(np.median([np.linalg.norm(T[:3, 3] - c) for T in poses])) if poses else 0.05
    for group, color, label, lw in ((initial, "tab:blue", "initial views", 1.2), (chosen, "tab:red",
                                     "chosen (FisherRF)", 1.6), (heldout, "0.6", "held-out views", 0.7)):
        for k, T in enumerate(group):
            seg = frustum_segments(T, fov[0], fov[1], depth)
            for e, s in enumerate(seg):
                ax.plot(*s.T, color=color, lw=lw, label=label if k == 0 and e == 0 else None)
            pts.append(seg.reshape(-1, 3))
            if group is chosen:
                ax.text(*T[:3, 3], f" {k + 1}", fontsize=8, color="tab:red")
    if candidates is not None and len(candidates):
        ax.scatter(*np.asarray(candidates).T, s=6, c="0.65", label="candidates")
        pts.append(np.asarray(candidates))
    ax.scatter(*c, s=80, c="k", marker="*", label="object")
    mid, half = equal_limits(np.concatenate(pts))
    ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half),
           zlim=(mid[2] - half, mid[2] + half), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((1, 1, 1))
    ax.set_title("views around the object (robot base frame, equal axes)", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    return fig


def plot_views_on_sphere(center: Sequence[float], initial: np.ndarray, chosen: np.ndarray,
                         candidates: np.ndarray | None, path: Path, fov: tuple[float, float] = (1.0, 0.8),
                         heldout: Sequence[np.ndarray] = ()) -> Path:
    """Views as frusta (``initial`` / ``chosen``: poses [M, 4, 4]) or, given positions [M, 3], as points."""
    def poses(a: Any) -> list[np.ndarray]:
        a = np.asarray(a, dtype=float)
        if a.ndim == 2 and a.shape[1] == 3:  # positions only: a camera looking at the object
            from nbs_edge.geometry import look_at

            return [look_at(p, center) for p in a if np.linalg.norm(p - np.asarray(center)) > 1e-9]
        return list(a.reshape(-1, 4, 4))

    return _save(views_on_sphere_figure(center, poses(initial), poses(chosen), candidates, fov, poses(heldout)
                                        if len(heldout) else ()), path)


# --------------------------------------------------------------------------- generic grid


def plot_image_grid(rows: Sequence[Sequence[np.ndarray]], row_titles: Sequence[str], path: Path,
                    col_titles: Sequence[str] | None = None, cmap: str = "viridis") -> Path:
    """A grid of images: each row a list of (H, W, 3) float [0, 1] or (H, W) arrays (colour-mapped)."""
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.4 * n_cols, 2.0 * n_rows), squeeze=False)
    for i, row in enumerate(rows):
        for j in range(n_cols):
            ax = axes[i][j]
            ax.axis("off")
            if j < len(row):
                img = np.asarray(row[j])
                if img.ndim == 2:
                    ax.imshow(img, cmap=cmap)
                else:
                    ax.imshow(np.clip(img, 0, 1))
            if j == 0:
                ax.set_title(row_titles[i], fontsize=8, loc="left")
            elif col_titles and i == 0 and j < len(col_titles):
                ax.set_title(col_titles[j], fontsize=8)
    fig.tight_layout()
    return _save(fig, path, dpi=100)
