"""Rasterizer forward+backward time: C kernel vs the pure-torch reference, measured in the same run.

    python -m bench.raster [--quick] [--threads 2]

Scenes: N Gaussians spread through a box in front of the camera, sizes chosen so that each pixel is
covered by about 30 Gaussians (before the transmittance early stop), random rotations/opacities/colours.
Writes bench/results/raster.json (a list of {backend, gaussians, width, height, fwd_bwd_ms, runs, peak_rss_mb}).
"""

from __future__ import annotations

import argparse
import math

import torch
from rich.console import Console
from rich.table import Table

from bench.common import median, peak_rss_mb, reset_peak_rss, set_threads, time_runs, write_results
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.types import RasterCamera

CASES = [(2_000, 64, 64), (10_000, 128, 128), (30_000, 256, 256)]
COVERAGE = 30.0  # Gaussians (2-sigma discs) covering an average pixel


def make_scene(n: int, width: int, height: int, seed: int = 0) -> tuple[list[torch.Tensor], RasterCamera]:
    """(means, quats, scales, opacities, colors), camera: a realistic, non-degenerate scene."""
    g = torch.Generator().manual_seed(seed)
    f = float(width)
    z = 2.5 + torch.rand(n, generator=g)  # 2.5 .. 3.5 m
    half_x, half_y = 0.5 * width / f * 2.5, 0.5 * height / f * 2.5
    x = (torch.rand(n, generator=g) * 2 - 1) * half_x * z / 2.5
    y = (torch.rand(n, generator=g) * 2 - 1) * half_y * z / 2.5
    means = torch.stack((x, y, z), dim=-1)
    sigma_px = math.sqrt(COVERAGE * width * height / (4 * math.pi * n))
    base = sigma_px * z[:, None] / f
    scales = base * torch.exp(0.4 * torch.randn(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    opacities = 0.1 + 0.8 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return [means, quats, scales, opacities, colors], RasterCamera(viewmat=torch.eye(4), K=K, width=width, height=height)


def fwd_bwd(params: list[torch.Tensor], camera: RasterCamera, backend: str, target: torch.Tensor) -> None:
    for p in params:
        p.grad = None
    out = rasterize(*params, camera, backend=backend)
    loss = (out.color - target).abs().mean() + 0.1 * out.depth.mean()
    loss.backward()


def run_case(n: int, width: int, height: int, backend: str, runs: int, max_seconds: float) -> dict:
    params, camera = make_scene(n, width, height)
    params = [p.requires_grad_(True) for p in params]
    target = torch.rand(height, width, 3, generator=torch.Generator().manual_seed(1))
    reset_peak_rss()
    times = time_runs(lambda: fwd_bwd(params, camera, backend, target), runs=runs, warmup=1,
                      max_seconds=max_seconds)
    return {"backend": backend, "gaussians": n, "width": width, "height": height,
            "fwd_bwd_ms": round(median(times), 3), "runs": len(times), "peak_rss_mb": round(peak_rss_mb(), 1)}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (under a minute)")
    parser.add_argument("--threads", type=int, default=None, help="torch and OpenMP threads (default: all cores)")
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    runs = {"kernel": 5 if args.quick else 30, "reference": 2 if args.quick else 7}
    budget = {"kernel": 4.0 if args.quick else 20.0, "reference": 6.0 if args.quick else 60.0}
    console = Console()
    rows: list[dict] = []
    table = Table(title=f"rasterize fwd+bwd, {threads} threads (median ms)")
    for col in ("gaussians", "image", "kernel ms", "reference ms", "ratio", "kernel RSS MB", "ref RSS MB"):
        table.add_column(col, justify="right")
    for n, w, h in CASES:
        by_backend = {}
        for backend in ("kernel", "reference"):
            console.print(f"[dim]{backend}: {n} Gaussians, {w}x{h} ...[/dim]")
            by_backend[backend] = run_case(n, w, h, backend, runs[backend], budget[backend])
            rows.append(by_backend[backend])
        k, r = by_backend["kernel"], by_backend["reference"]
        table.add_row(str(n), f"{w}x{h}", f"{k['fwd_bwd_ms']:.1f}", f"{r['fwd_bwd_ms']:.1f}",
                      f"{r['fwd_bwd_ms'] / k['fwd_bwd_ms']:.1f}x", f"{k['peak_rss_mb']:.0f}", f"{r['peak_rss_mb']:.0f}")
    console.print(table)
    path = write_results("raster", rows)
    console.print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    main()
