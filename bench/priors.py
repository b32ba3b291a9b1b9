"""Per-mask depth alignment speed: one 320x240 view with 200 overlapping masks.

    python -m bench.priors [--quick] [--masks 200] [--robust huber|none]

Times ``align_depth`` (global fit, then every mask's Huber fit by vectorised IRLS, background and
object masks, the sensor-based boundary correction) and, as the baseline in the same run, the straightforward per-mask Python loop
(boolean-indexed full-image work and an IRLS loop per mask) on the same data. Target: well under
100 ms per view. Writes bench/results/priors.json.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console

from bench.common import median, set_threads, time_runs, write_results
from nbs_edge.config import AlignmentConfig
from nbs_edge.priors.alignment import align_depth, robust_delta

H, W = 240, 320


def synthetic_view(n_masks: int, seed: int = 0):
    """Mono depth, sensor depth (20 % holes, noise, per-mask affine error) and masks [M, H, W] (ellipses)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    masks = np.zeros((n_masks, H, W), bool)
    for i in range(n_masks):
        cy, cx = rng.uniform(0, H), rng.uniform(0, W)
        ry, rx = rng.uniform(5, 45, 2)
        masks[i] = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1
    areas = masks.sum(axis=(1, 2))
    masks = masks[np.argsort(-areas)]
    mono = (0.5 + 0.3 * np.sin(xx / 40.0) + 0.2 * np.cos(yy / 30.0) + 0.5).astype(np.float32)
    s = rng.uniform(0.8, 1.2, n_masks)
    t = rng.uniform(-0.05, 0.05, n_masks)
    sensor = 1.1 * mono.astype(np.float64) + 0.02
    for i in range(n_masks):  # data generation, not timed
        sensor[masks[i]] = s[i] * mono[masks[i]] + t[i]
    sensor += rng.normal(0, 0.003, (H, W))
    sensor[rng.random((H, W)) < 0.2] = 0
    return mono, sensor.astype(np.float32), masks


def loop_align(mono: np.ndarray, sensor: np.ndarray, masks: np.ndarray, cfg: AlignmentConfig) -> np.ndarray:
    """The baseline: one mask at a time, full-image boolean work and an IRLS loop per mask."""
    x = mono.astype(np.float64)
    y = sensor.astype(np.float64)
    valid = y > 0

    def fit(sel, delta=cfg.huber_delta_m):
        xs, ys = x[sel], y[sel]
        w = np.ones_like(xs)
        s = t = 0.0
        for _ in range(cfg.irls_iterations if cfg.robust == "huber" else 1):
            A = np.stack([xs, np.ones_like(xs)], 1) * np.sqrt(w)[:, None]
            (s_new, t_new), *_ = np.linalg.lstsq(A, ys * np.sqrt(w), rcond=None)
            converged = abs(s_new - s) + abs(t_new - t) < 1e-10
            s, t = s_new, t_new
            if converged:
                break
            r = np.abs(ys - (s * xs + t))
            w = delta / np.maximum(r, delta)
        return s, t

    gs, gt = fit(valid, robust_delta(x[valid], y[valid], cfg.huber_delta_m))  # same global rule
    out = np.maximum(gs * x + gt, 0)
    labels = np.full((H, W), -1)
    for i, m in enumerate(masks):
        labels[m] = i
    for i, _ in enumerate(masks):
        owned = labels == i
        sel = owned & valid
        if sel.sum() >= cfg.min_valid_pixels:
            s, t = fit(sel)
            if s > 0:
                out[owned] = np.maximum(s * x[owned] + t, 0)
    bg = labels < 0
    if (bg & valid).sum() >= cfg.min_valid_pixels:
        s, t = fit(bg & valid)
        out[bg] = np.maximum(s * x[bg] + t, 0)
    return out.astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs")
    ap.add_argument("--masks", type=int, default=200)
    ap.add_argument("--robust", choices=["huber", "none"], default="huber")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    threads = set_threads(args.threads)
    console = Console()
    cfg = AlignmentConfig(robust=args.robust)
    mono, sensor, masks = synthetic_view(args.masks)
    runs = 5 if args.quick else 21
    result = align_depth(mono, sensor, masks, cfg=cfg)
    # the loop has no boundary correction: agreement is checked on the per-mask fits alone
    uncorrected = align_depth(mono, sensor, masks, cfg=cfg.model_copy(update={"relabel_sigmas": 0.0}))
    reference = loop_align(mono, sensor, masks, cfg)
    agree = float(np.max(np.abs(uncorrected.depth - reference)))
    cpu0 = time.process_time()
    ms = median(time_runs(lambda: align_depth(mono, sensor, masks, cfg=cfg), runs=runs, warmup=2))
    cpu_ms = (time.process_time() - cpu0) * 1e3 / (runs + 2)
    base_ms = median(time_runs(lambda: loop_align(mono, sensor, masks, cfg), runs=max(3, runs // 4), warmup=1))
    r = result.report
    row = {
        "image": f"{W}x{H}", "masks": args.masks, "robust": args.robust, "threads": threads,
        "align_ms_median": ms, "align_cpu_ms_mean": cpu_ms, "loop_baseline_ms_median": base_ms, "speedup_vs_loop": base_ms / ms,
        "max_abs_diff_vs_loop_m": agree, "fitted": r.fitted, "fell_back": r.fell_back, "empty": r.empty,
        "relabelled": r.relabelled, "sensor_kept": r.sensor_kept,
        "target_ms": 100.0, "meets_target": ms < 100.0,
    }
    path = write_results("priors", [row])
    console.print(f"align_depth {W}x{H}, {args.masks} masks ({args.robust}): median [bold]{ms:.1f} ms[/] "
                  f"(target < 100 ms; CPU time {cpu_ms:.1f} ms); per-mask loop baseline {base_ms:.1f} ms -> {base_ms / ms:.1f}x faster")
    console.print(f"masks fitted {r.fitted}, fell back {r.fell_back}, empty {r.empty}; boundary correction: "
                  f"{r.relabelled} px relabelled, {r.sensor_kept} px sensor kept; "
                  f"max |vectorised - loop| (no correction) = {agree:.2e} m; wrote {path}")


if __name__ == "__main__":
    main()
