"""Figures of a run (PNG): training curves, views on the sphere, image grids (renders against ground
truth, uncertainty maps); and metrics.json writing."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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


def plot_training_curves(history: Sequence[dict[str, float]], view_steps: Sequence[int], path: Path) -> Path:
    """Loss (log scale) and Gaussian count against step; vertical lines where views were added.

    history: dicts with at least ``step`` and ``loss``; optional ``gaussians``, ``psnr``.
    """
    steps = np.array([h["step"] for h in history])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].semilogy(steps, [max(h["loss"], 1e-8) for h in history], lw=1)
    axes[0].set(xlabel="step", ylabel="training loss", title="loss")
    if any("gaussians" in h for h in history):
        axes[1].plot(steps, [h.get("gaussians", np.nan) for h in history], lw=1, color="tab:green")
    axes[1].set(xlabel="step", ylabel="Gaussians", title="model size")
    for ax in axes:
        for s in view_steps:
            ax.axvline(s, color="tab:red", lw=0.8, alpha=0.6)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_views_on_sphere(center: Sequence[float], initial: np.ndarray, chosen: np.ndarray,
                         candidates: np.ndarray | None, path: Path) -> Path:
    """Camera positions (M, 3) around the object: initial (blue), chosen in order (red, numbered), candidates (grey)."""
    c = np.asarray(center, dtype=float)
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(111, projection="3d")
    if candidates is not None and len(candidates):
        ax.scatter(*candidates.T, s=8, c="0.7", label="candidates")
    if len(initial):
        ax.scatter(*np.asarray(initial).T, s=30, c="tab:blue", label="initial views")
    if len(chosen):
        ch = np.asarray(chosen)
        ax.scatter(*ch.T, s=40, c="tab:red", label="chosen (FisherRF)")
        for i, p in enumerate(ch):
            ax.text(*p, str(i + 1), fontsize=8)
    ax.scatter(*c, s=80, c="k", marker="*", label="object")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="views around the object")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
