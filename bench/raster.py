"""Rasterizer forward+backward time: C kernel vs the pure-torch reference, measured in the same run.

    python -m bench.raster [--quick] [--threads 2]

Scenes: N Gaussians spread through a box in front of the camera, sizes chosen so that each pixel is
covered by about 30 Gaussians (before the transmittance early stop), random rotations/opacities/colours.
Writes bench/results/raster.json (a list of {backend, gaussians, width, height, fwd_bwd_ms, runs, peak_rss_mb}
plus cpu_ms: process CPU time per iteration, threads, and the 1-minute load average while measuring; when other
processes load the machine, wall times degrade much more than cpu_ms). Each case runs in its own interpreter
with OMP_WAIT_POLICY=PASSIVE unless set (idle OpenMP threads sleep rather than spin).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import torch
from rich.console import Console
from rich.progress import Progress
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
    warmup = 0 if backend == "reference" and runs <= 1 else 1
    cpu: list[float] = []
    times = time_runs(lambda: fwd_bwd(params, camera, backend, target), runs=runs, warmup=warmup,
                      max_seconds=max_seconds, cpu_ms=cpu)
    return {"backend": backend, "gaussians": n, "width": width, "height": height,
            "fwd_bwd_ms": round(median(times), 3), "runs": len(times), "peak_rss_mb": round(peak_rss_mb(), 1),
            "cpu_ms": round(median(cpu), 3), "threads": torch.get_num_threads(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def run_case_subprocess(n: int, width: int, height: int, backend: str, runs: int, max_seconds: float,
                        threads: int) -> dict:
    """One case in a fresh interpreter, so its peak RSS is its own (freed heap of earlier cases is not counted)."""
    cmd = [sys.executable, "-m", "bench.raster", "--worker", backend, str(n), str(width), str(height), str(runs),
           str(max_seconds), "--threads", str(threads)]
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    # Idle OpenMP threads (torch's and the kernel's, one libgomp) sleep instead of spinning: on a shared,
    # loaded machine spinning made 2-thread runs ~20x slower (measured 750 ms vs 36 ms per iteration).
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"bench.raster worker failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (under a minute on a quiet machine)")
    parser.add_argument("--threads", type=int, default=None, help="torch and OpenMP threads (default: all cores)")
    parser.add_argument("--worker", nargs=6, metavar=("BACKEND", "N", "W", "H", "RUNS", "MAX_S"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    if args.worker:
        backend, n, w, h, runs, max_s = args.worker
        print(json.dumps(run_case(int(n), int(w), int(h), backend, int(runs), float(max_s))))
        return []
    runs = {"kernel": 5 if args.quick else 30, "reference": 1 if args.quick else 7}
    budget = {"kernel": 3.0 if args.quick else 20.0, "reference": 4.0 if args.quick else 60.0}
    console = Console(width=max(120, Console().width))
    rows: list[dict] = []
    table = Table(title=f"rasterize fwd+bwd, {threads} threads (median ms)")
    for col in ("gaussians", "image", "kernel ms", "reference ms", "ratio", "kernel CPU ms", "ref CPU ms",
                "kernel RSS MB", "ref RSS MB"):
        table.add_column(col, justify="right")
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("bench.raster", total=2 * len(CASES))
        for n, w, h in CASES:
            by_backend = {}
            for backend in ("kernel", "reference"):
                progress.update(task, description=f"{backend}: {n} Gaussians, {w}x{h}")
                by_backend[backend] = run_case_subprocess(n, w, h, backend, runs[backend], budget[backend], threads)
                rows.append(by_backend[backend])
                progress.advance(task)
            k, r = by_backend["kernel"], by_backend["reference"]
            table.add_row(str(n), f"{w}x{h}", f"{k['fwd_bwd_ms']:.1f}", f"{r['fwd_bwd_ms']:.1f}",
                          f"{r['fwd_bwd_ms'] / k['fwd_bwd_ms']:.1f}x", f"{k['cpu_ms']:.1f}", f"{r['cpu_ms']:.1f}",
                          f"{k['peak_rss_mb']:.0f}",
                          f"{r['peak_rss_mb']:.0f}")
    console.print(table)
    console.print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    path = write_results("raster", rows)
    console.print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    main()
