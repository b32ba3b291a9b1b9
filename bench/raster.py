"""Rasterizer forward+backward time: the C pipeline, round 1's path and the pure-torch reference, in the same run.

    python -m bench.raster [--quick] [--threads 2] [--torch-threads 1]

Backends: ``kernel`` (native projection and binning, block compositing), ``kernel-v1`` (round 1: torch
projection and binning, round 1's compositing) and ``reference`` (pure torch; skipped at 50k, minutes per run).
Scenes: N Gaussians spread through a box in front of the camera, sizes chosen so that each pixel is covered by
about 30 Gaussians (before the transmittance early stop), random rotations/opacities/colours; cases 2k/64x64,
10k/128x128, 30k/256x256 and a camera-realistic 50k/320x240.
Writes bench/results/raster.json, a list of rows {backend, gaussians, width, height, fwd_bwd_ms, runs,
peak_rss_mb, cpu_ms (process CPU time per iteration), threads (torch), raster_threads, load_avg_1min, commit};
kernel rows add pairs (pixel-Gaussian evaluations the compositing is given per pass), pairs_per_s (pairs /
fwd_bwd time), ceiling_pairs_per_s (the same per-pair arithmetic in a register loop on the same threads) and
ceiling_fraction. Each case runs in its own interpreter (its peak RSS is its own) with OMP_WAIT_POLICY=PASSIVE
unless set; when other processes load the machine, wall times degrade much more than cpu_ms.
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

from bench.common import (
    git_commit,
    median,
    peak_rss_mb,
    reset_peak_rss,
    set_threads,
    time_runs,
    write_results,
)
from nbs_edge.splat import kernel
from nbs_edge.splat.prepare import prepare
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.types import RasterCamera

CASES = [(2_000, 64, 64), (10_000, 128, 128), (30_000, 256, 256), (50_000, 320, 240)]
BACKENDS = ("kernel", "kernel-v1", "reference")
REFERENCE_MAX_GAUSSIANS = 30_000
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


def pair_counts(params: list[torch.Tensor], camera: RasterCamera) -> int:
    """Pixel-Gaussian pairs the compositing is given for this scene (kernel.block_pairs)."""
    means, quats, scales, opacities, _ = (p.detach() for p in params)
    with torch.no_grad():
        prep = prepare(means, quats, scales, opacities, camera, "kernel")
    return kernel.block_pairs(prep.proj.means2d, prep.proj.conics, opacities, prep.bins)


def run_case(n: int, width: int, height: int, backend: str, runs: int, max_seconds: float) -> dict:
    params, camera = make_scene(n, width, height)
    params = [p.requires_grad_(True) for p in params]
    target = torch.rand(height, width, 3, generator=torch.Generator().manual_seed(1))
    reset_peak_rss()
    warmup = 0 if backend == "reference" and runs <= 1 else 1
    cpu: list[float] = []
    times = time_runs(lambda: fwd_bwd(params, camera, backend, target), runs=runs, warmup=warmup,
                      max_seconds=max_seconds, cpu_ms=cpu)
    row = {"backend": backend, "gaussians": n, "width": width, "height": height,
           "fwd_bwd_ms": round(median(times), 3), "runs": len(times), "peak_rss_mb": round(peak_rss_mb(), 1),
           "cpu_ms": round(median(cpu), 3), "threads": torch.get_num_threads(),
           "raster_threads": kernel.kernel_threads(), "load_avg_1min": round(os.getloadavg()[0], 2)}
    if backend == "kernel":
        pairs = pair_counts(params, camera)
        ceiling = kernel.fma_ceiling_pairs_per_s()
        row.update(pairs=pairs, pairs_per_s=round(pairs / (row["fwd_bwd_ms"] / 1e3)), ceiling_pairs_per_s=round(ceiling),
                   ceiling_fraction=round(pairs / (row["fwd_bwd_ms"] / 1e3) / ceiling, 4),
                   simd=kernel.SIMD_LEVELS[kernel.simd_level()])
    return row


def run_case_subprocess(n: int, width: int, height: int, backend: str, runs: int, max_seconds: float,
                        threads: int, torch_threads: int) -> dict:
    """One case in a fresh interpreter, so its peak RSS is its own (freed heap of earlier cases is not counted)."""
    cmd = [sys.executable, "-m", "bench.raster", "--worker", backend, str(n), str(width), str(height), str(runs),
           str(max_seconds), "--threads", str(threads), "--torch-threads", str(torch_threads)]
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    # Idle OpenMP threads (torch's and the kernel's, one libgomp) sleep instead of spinning: on a shared,
    # loaded machine spinning made 2-thread runs ~20x slower (measured 750 ms vs 36 ms per iteration).
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"bench.raster worker failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _ratio(a: dict | None, b: dict | None) -> str:
    return f"{b['fwd_bwd_ms'] / a['fwd_bwd_ms']:.2f}x" if a and b else "-"


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (under a minute on a quiet machine)")
    parser.add_argument("--threads", type=int, default=None, help="the kernel's OpenMP threads (default: all cores)")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads for the kernel backends (the runtime's setting; reference: --threads)")
    parser.add_argument("--worker", nargs=6, metavar=("BACKEND", "N", "W", "H", "RUNS", "MAX_S"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    if args.worker:
        backend, n, w, h, runs, max_s = args.worker
        torch.set_num_threads(threads if backend == "reference" else args.torch_threads)
        kernel.set_kernel_threads(threads)
        print(json.dumps(run_case(int(n), int(w), int(h), backend, int(runs), float(max_s))))
        return []
    runs = {"kernel": 5 if args.quick else 30, "kernel-v1": 5 if args.quick else 30,
            "reference": 1 if args.quick else 7}
    budget = {"kernel": 3.0 if args.quick else 20.0, "kernel-v1": 3.0 if args.quick else 20.0,
              "reference": 4.0 if args.quick else 60.0}
    console = Console(width=max(120, Console().width))
    commit = git_commit()
    rows: list[dict] = []
    table = Table(title=f"rasterize fwd+bwd: kernel on {threads} threads, torch on {args.torch_threads} (median ms)")
    for col in ("gaussians", "image", "kernel ms", "v1 ms", "ref ms", "vs v1", "vs ref", "Mpairs/s", "ceiling",
                "kernel RSS MB"):
        table.add_column(col, justify="right")
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("bench.raster", total=len(BACKENDS) * len(CASES))
        for n, w, h in CASES:
            by_backend: dict[str, dict] = {}
            for backend in BACKENDS:
                progress.update(task, description=f"{backend}: {n} Gaussians, {w}x{h}")
                if backend == "reference" and n > REFERENCE_MAX_GAUSSIANS:
                    progress.advance(task)
                    continue
                row = run_case_subprocess(n, w, h, backend, runs[backend], budget[backend], threads,
                                          args.torch_threads)
                row["commit"] = commit
                by_backend[backend] = row
                rows.append(row)
                progress.advance(task)
            k, v1, r = by_backend["kernel"], by_backend.get("kernel-v1"), by_backend.get("reference")
            table.add_row(str(n), f"{w}x{h}", f"{k['fwd_bwd_ms']:.1f}", f"{v1['fwd_bwd_ms']:.1f}" if v1 else "-",
                          f"{r['fwd_bwd_ms']:.0f}" if r else "skipped", _ratio(k, v1), _ratio(k, r),
                          f"{k['pairs_per_s'] / 1e6:.0f}", f"{k['ceiling_fraction']:.1%} of {k['ceiling_pairs_per_s'] / 1e6:.0f}",
                          f"{k['peak_rss_mb']:.0f}")
    console.print(table)
    k10 = next(r for r in rows if r["backend"] == "kernel" and r["gaussians"] == 10_000)
    console.print(f"target <= 15 ms at 10k/128x128: {k10['fwd_bwd_ms']:.1f} ms "
                  f"({'met' if k10['fwd_bwd_ms'] <= 15 else 'NOT met'}); load average (1 min) "
                  f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; commit {commit}")
    path = write_results("raster", rows)
    console.print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    main()
