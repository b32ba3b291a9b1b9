"""PNG figures of the calibration results (matplotlib, Agg): what a person looks at before trusting one."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from nbs_edge.calibration.files import atomic_write_bytes
from nbs_edge.calibration.handeye import HandEyeResult
from nbs_edge.calibration.intrinsics import COVERAGE_GRID, IntrinsicsResult


def _figure(w_in: float, h_in: float):  # noqa: ANN202 - matplotlib Figure
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(w_in, h_in), dpi=100)


def _save(fig, path: str | Path) -> Path:  # noqa: ANN001
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def intrinsics_figure(result: IntrinsicsResult, path: str | Path, residual_scale: float | None = None) -> Path:
    """Corner coverage over the image (cells with corners shaded), the residual vectors (scaled), and the
    per-view RMS (rejected views in red)."""
    cam = result.camera
    fig = _figure(13, 4.4)
    ax0, ax1, ax2 = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1, 1, 0.8]})
    pts = np.concatenate(list(result.corners_cv.values())) if result.corners_cv else np.zeros((0, 2))
    gx, gy = COVERAGE_GRID
    hist, _, _ = np.histogram2d(pts[:, 1] + 0.5, pts[:, 0] + 0.5, bins=(gy, gx),
                                range=((0, cam.height), (0, cam.width)))
    ax0.imshow(hist > 0, extent=(0, cam.width, cam.height, 0), cmap="Greens", alpha=0.35, vmin=0, vmax=1.5)
    for c in result.corners_cv.values():
        ax0.plot(c[:, 0] + 0.5, c[:, 1] + 0.5, ".", ms=2)
    ax0.set(xlim=(0, cam.width), ylim=(cam.height, 0), aspect="equal",
            title=f"corners of {result.views_used} views: {result.coverage():.0%} of cells covered")
    res = np.concatenate(list(result.residuals_px.values())) if result.residuals_px else np.zeros((0, 2))
    scale = residual_scale or (0.05 * cam.width / max(float(np.percentile(np.linalg.norm(res, axis=1), 95)), 1e-6)
                               if len(res) else 1.0)
    ax1.quiver(pts[:, 0] + 0.5, pts[:, 1] + 0.5, res[:, 0] * scale, res[:, 1] * scale, angles="xy",
               scale_units="xy", scale=1, width=0.003)
    ax1.set(xlim=(0, cam.width), ylim=(cam.height, 0), aspect="equal",
            title=f"residuals x{scale:.0f} (RMS {result.rms_px:.3f} px)")
    names = list(result.per_view_px) + list(result.rejected)
    errs = list(result.per_view_px.values()) + list(result.rejected.values())
    colors = ["tab:blue"] * len(result.per_view_px) + ["tab:red"] * len(result.rejected)
    ax2.barh(range(len(names)), errs, color=colors)
    ax2.set_yticks(range(len(names)), names, fontsize=6)
    ax2.invert_yaxis()
    ax2.set(xlabel="RMS reprojection error (px)", title="per view (red: rejected)")
    fig.suptitle(f"{result.model} ({result.terms}) {cam.width}x{cam.height}: fx {cam.fx:.2f} fy {cam.fy:.2f} "
                 f"cx {cam.cx:.2f} cy {cam.cy:.2f}")
    fig.tight_layout()
    return _save(fig, path)


def hand_eye_figure(result: HandEyeResult, names: list[str], path: str | Path) -> Path:
    """Consistency of every OpenCV method, and the chosen one's board-corner spread per view."""
    fig = _figure(11, 4)
    ax0, ax1 = fig.subplots(1, 2)
    ms = [m for m, r in result.methods.items() if r.consistency is not None]
    cons = [result.methods[m].consistency for m in ms]
    x = np.arange(len(ms))
    ax0.bar(x - 0.2, [c.translation_mm for c in cons], 0.4, label="translation (mm)")  # type: ignore[union-attr]
    ax0.bar(x + 0.2, [c.rotation_deg * 10 for c in cons], 0.4, label="rotation (deg x10)")  # type: ignore[union-attr]
    ax0.set_xticks(x, [f"{m}{' *' if m == result.method else ''}" for m in ms])
    ax0.set(title="board pose spread over views, per method (* chosen)")
    ax0.legend(fontsize=8)
    per = result.consistency.per_view_mm
    ax1.bar(np.arange(len(per)), per)
    ax1.set_xticks(np.arange(len(per)), names[: len(per)], rotation=90, fontsize=6)
    ax1.set(ylabel="board corner distance from the mean (mm)", title=f"{result.method}: per view")
    fig.tight_layout()
    return _save(fig, path)


__all__ = ["hand_eye_figure", "intrinsics_figure"]
