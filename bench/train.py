"""Training throughput: steps/s of the full NBS step (render + every loss + backward + Adam + densify).

    python -m bench.train [--quick] [--threads 2] [--torch-threads 1] [--no-reference]

Scene: N random Gaussians filling a ball of radius 0.5 m (about 30 Gaussians over an average object
pixel), seen by 8 cameras on an orbit at 1 m; cases 10k and 20k at 128x128 and a camera-realistic
50k at 320x240. Backends: ``kernel`` (the native pipeline and fused losses), ``kernel-v1`` (round 1's
path: torch projection, SH, binning and losses around round 1's compositing) and ``reference`` (pure
torch, 128x128 only). Targets (image, depth, mono depth, object
mask) are renders of that scene. The trained model starts from the scene with jittered means and
grey colours. One view per step, full loss set (0.8 L1 + 0.2 (1 - SSIM), Pearson depth, depth TV,
scale regulariser every 10 steps, normal loss, flattening, mask BCE, camera corrections), SH degree
+1 every 10 steps up to 3, densification on (refinement every 25 steps, capped at 1.1 N, so the
timed model holds N..1.1 N Gaussians; the mean is reported). Each case runs in its own interpreter (its peak RSS is its own). Warm-up: the first 30 steps (SH ramp,
first Adam steps, first densification) are not timed, so every timed step runs at SH degree 3.
Writes bench/results/train.json: a list of {backend, gaussians, width,
height, steps_per_s (median wall), peak_rss_mb, cpu_ms_per_step (process CPU time of all threads
per step: less sensitive to other load on the machine than wall time), render_fwd_bwd_ms (the
floor measured in the same run: render + backward alone, no losses or optimizer), ..., commit};
kernel rows add pairs, pairs_per_s (of the render floor) and ceiling_pairs_per_s (bench.raster).

OpenMP worker threads that spin after each parallel region starve the main thread on this 2-core
machine, so the benchmark defaults to ``OMP_WAIT_POLICY=PASSIVE`` (set before torch is imported;
override it in the environment to compare). Wall time depends strongly on other processes: with one
other busy process on this 2-core machine, every 2-thread parallel region waits for its descheduled
thread and the same step takes ~1.5x longer, while ``cpu_ms_per_step`` barely moves; the 1-minute
load average at the start of each case is recorded (``load_avg``) so runs can be compared.

Threads: the C kernel runs on all cores (``NBS_RASTER_THREADS``, default ``--threads``) while torch's
own intra-op pool gets ``--torch-threads`` (default 1) for the kernel backend. The step's torch ops are
small (10k rows, 128x128 maps); splitting each over a second OpenMP runtime's 2 threads cost more
than it saved: on a quiet machine 2 torch threads gave ~11-13 steps/s, 1 torch thread + 2 kernel
threads ~20 steps/s (the reference backend keeps ``--threads`` torch threads).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from bench.common import (  # noqa: E402
    git_commit,
    median,
    peak_rss_mb,
    reset_peak_rss,
    set_threads,
    time_runs,
    write_results,
)
from nbs_edge.config import SplatConfig, TrainConfig  # noqa: E402
from nbs_edge.geometry import PinholeCamera  # noqa: E402
from nbs_edge.splat import kernel  # noqa: E402
from nbs_edge.splat.model import Gaussians  # noqa: E402
from nbs_edge.splat.prepare import prepare  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402
from nbs_edge.splat.views import TrainingView, orbit_poses  # noqa: E402

CASES = [(10_000, 128, 128), (20_000, 128, 128), (50_000, 320, 240)]
REFERENCE_MAX_PIXELS = 128 * 128
VIEWS = 8
COVERAGE = 30.0


def make_scene(n: int, seed: int = 0, width: int = 128, height: int = 128) -> tuple[Gaussians, list[TrainingView]]:
    """Ground-truth Gaussians and the 8 rendered training views (image, depth, mono depth, mask)."""
    g = torch.Generator().manual_seed(seed)
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    means = 0.5 * dirs * torch.rand(n, 1, generator=g) ** (1 / 3)
    cam = PinholeCamera.from_fov(width, height, 60)
    object_px = math.pi * (cam.fx * 0.5 / 1.0) ** 2
    sigma = math.sqrt(COVERAGE * object_px / (4 * math.pi * n)) / cam.fx
    scales = sigma * torch.exp(0.3 * torch.randn(n, 3, generator=g))
    gt = Gaussians.create(means, scales, torch.randn(n, 4, generator=g), 0.2 + 0.7 * torch.rand(n, generator=g),
                          torch.rand(n, 3, generator=g), torch.where(means[:, :1] > 0, 4.0, -4.0))
    views = []
    with torch.no_grad():
        for i, T in enumerate(orbit_poses(VIEWS, 0.9, 0.45)):
            v = TrainingView(torch.zeros(height, width, 3), cam, T)
            out = gt.render(v.raster_camera)
            depth = torch.where(out.alpha > 0.5, out.depth_normalized, torch.zeros_like(out.alpha))
            views.append(TrainingView(out.color[..., :3].clamp(0, 1), cam, T, depth=depth,
                                      mono_depth=torch.where(depth > 0, 0.7 * depth + 0.1, depth),
                                      object_mask=(out.color[..., 3] > 0).float(), name=f"bench{i}"))
    return gt, views


def make_trainer(gt: Gaussians, views: list[TrainingView], backend: str, threads: int) -> Trainer:
    g = torch.Generator().manual_seed(1)
    n = gt.num_gaussians
    init = Gaussians.create(gt.means.detach() + 0.01 * torch.randn(n, 3, generator=g), gt.scales.detach(),
                            gt.quats.detach(), 0.5, sh_degree=3)
    cfg = TrainConfig(steps=3000)
    cfg.losses.depth_tv = 2.0
    cfg.losses.flatten = 0.01
    cfg.densify.warmup_steps = 20
    cfg.densify.every = 25
    cfg.densify.max_gaussians = int(1.1 * n)
    splat = SplatConfig(sh_degree=3, sh_increase_every=10, torch_threads=threads)
    return Trainer(init, views, cfg, splat, backend=backend)


WARMUP_STEPS = 30  # SH degree reaches 3 at step 30 (sh_increase_every=10)


def run_case(n: int, backend: str, steps: int, threads: int, scene, warmup: int = WARMUP_STEPS) -> dict:
    """``threads``: torch intra-op threads of the trainer (the kernel's come from NBS_RASTER_THREADS)."""
    gt, views = scene
    torch.set_num_threads(threads)  # this entry point's choice; the trainer's kernel calls use raster_threads
    trainer = make_trainer(gt, views, backend, threads)
    reset_peak_rss()
    sizes: list[int] = []

    def one() -> None:
        sizes.append(trainer.step().num_gaussians)

    for _ in range(warmup):  # SH ramp to degree 3, first Adam steps, first densification
        one()
    sizes.clear()
    load_avg = os.getloadavg()[0]
    cpu0 = time.process_time()
    times = time_runs(one, runs=steps, warmup=0, max_seconds=20.0)
    cpu_ms = (time.process_time() - cpu0) * 1e3 / len(times)
    ms = median(times)
    model, cam = trainer.model, views[0].raster_camera
    background = torch.zeros(3 + model.num_extras)

    def render_only() -> None:  # the floor: render at SH 3 with normals, forward + backward, no losses
        out = model.render(cam, 3, background, normals=True, backend=backend)
        (out.color.sum() + out.depth_normalized.sum() + out.normals.sum()).backward()

    render_ms = None
    if backend.startswith("kernel"):
        with kernel.scoped_threads(trainer.splat.raster_threads):
            render_ms = median(time_runs(render_only, runs=15, warmup=0, max_seconds=10.0))
    for p in model.params.values():
        p.grad = None
    extra = {}
    if backend == "kernel":
        with torch.no_grad(), kernel.scoped_threads(trainer.splat.raster_threads):
            prep = prepare(model.means, model.params["quats"], model.scales, model.opacities, cam, "kernel")
            pairs = kernel.block_pairs(prep.proj.means2d, prep.proj.conics, model.opacities, prep.bins)
            ceiling = kernel.fma_ceiling_pairs_per_s()
        extra = {"pairs": pairs, "pairs_per_s": round(pairs / (render_ms / 1e3)), "ceiling_pairs_per_s": round(ceiling)}
    width, height = cam.width, cam.height
    return {"backend": backend, "gaussians": n, "width": width, "height": height, "steps_per_s": 1e3 / ms,
            "step_ms": ms, "render_fwd_bwd_ms": render_ms, "cpu_ms_per_step": cpu_ms, "runs": len(times), "gaussians_mean": sum(sizes) / len(sizes),
            "gaussians_final": trainer.model.num_gaussians, "peak_rss_mb": peak_rss_mb(),
            "warmup_steps": warmup, "sh_degree_timed": trainer.active_sh_degree(), "load_avg": load_avg,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""), "torch_threads": threads,
            "raster_threads": int(os.environ.get("NBS_RASTER_THREADS", "0") or 0), **extra}


def run_case_subprocess(n: int, width: int, height: int, backend: str, steps: int, warmup: int,
                        torch_threads: int) -> dict:
    """One case in a fresh interpreter, so its peak RSS is its own (not the heap an earlier case left behind)."""
    cmd = [sys.executable, "-m", "bench.train", "--worker", backend, str(n), str(width), str(height), str(steps),
           str(warmup), "--torch-threads", str(torch_threads)]
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"bench.train worker failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (same cases), under a minute")
    ap.add_argument("--threads", type=int, default=None, help="cores for the C kernel (default: all)")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (kernel backend)")
    ap.add_argument("--no-reference", action="store_true", help="skip the slow pure-torch reference")
    ap.add_argument("--worker", nargs=6, metavar=("BACKEND", "N", "W", "H", "STEPS", "WARMUP"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    threads = set_threads(args.threads)
    os.environ.setdefault("NBS_RASTER_THREADS", str(threads))
    if args.worker:
        backend, n, w, h, steps, warmup = args.worker
        scene = make_scene(int(n), width=int(w), height=int(h))
        print(json.dumps(run_case(int(n), backend, int(steps), args.torch_threads, scene, int(warmup))))
        return
    console = Console()
    commit = git_commit()
    rows = []
    for n, width, height in CASES:
        backends = ["kernel", "kernel-v1"]
        if not args.no_reference and width * height <= REFERENCE_MAX_PIXELS:
            backends.append("reference")
        for backend in backends:
            if backend.startswith("kernel"):
                steps, warmup = (30 if args.quick else 150), WARMUP_STEPS
            else:
                steps, warmup = (2, 0) if args.quick else (6, 1)
            torch_threads = args.torch_threads if backend.startswith("kernel") else threads
            rows.append({**run_case_subprocess(n, width, height, backend, steps, warmup, torch_threads), "commit": commit})
            r = rows[-1]
            console.print(f"{backend:9s} N={n:6d} {width}x{height} {r['steps_per_s']:7.2f} steps/s  ({r['step_ms']:.1f} ms, "
                          f"{r['runs']} runs, CPU {r['cpu_ms_per_step']:.1f} ms/step, N mean {r['gaussians_mean']:.0f}, "
                          f"peak RSS {r['peak_rss_mb']:.0f} MB)")
    table = Table(title=f"bench.train: full NBS step, {VIEWS} views, kernel on "
                        f"{os.environ['NBS_RASTER_THREADS']} threads, torch on {args.torch_threads} (kernel) / {threads} (ref)")
    for col in ("backend", "N", "image", "steps/s", "ms/step", "render ms", "CPU ms", "x v1", "x ref", "RSS MB"):
        table.add_column(col)
    for r in rows:
        def same(backend: str, r: dict = r) -> dict | None:
            return next((x for x in rows if x["backend"] == backend and x["gaussians"] == r["gaussians"]
                         and x["width"] == r["width"]), None)

        v1, ref = same("kernel-v1"), same("reference")
        table.add_row(r["backend"], str(r["gaussians"]), f"{r['width']}x{r['height']}", f"{r['steps_per_s']:.2f}",
                      f"{r['step_ms']:.1f}", f"{r['render_fwd_bwd_ms']:.1f}" if r["render_fwd_bwd_ms"] else "-",
                      f"{r['cpu_ms_per_step']:.1f}", f"{r['steps_per_s'] / v1['steps_per_s']:.2f}x" if v1 else "-",
                      f"{r['steps_per_s'] / ref['steps_per_s']:.1f}x" if ref else "-", f"{r['peak_rss_mb']:.0f}")
    console.print(table)
    k10 = next(r for r in rows if r["backend"] == "kernel" and r["gaussians"] == 10_000)
    k50 = next(r for r in rows if r["backend"] == "kernel" and r["gaussians"] == 50_000)
    console.print(f"targets: >= 30 steps/s at 10k/128x128: {k10['steps_per_s']:.1f} "
                  f"({'met' if k10['steps_per_s'] >= 30 else 'NOT met'}); >= 6 steps/s at 50k/320x240: "
                  f"{k50['steps_per_s']:.1f} ({'met' if k50['steps_per_s'] >= 6 else 'NOT met'}); peak RSS < 2 GB "
                  f"at 50k: {k50['peak_rss_mb']:.0f} MB ({'met' if k50['peak_rss_mb'] < 2048 else 'NOT met'}); "
                  f"load average {os.getloadavg()[0]:.1f}; commit {commit}")
    path = write_results("train", rows)
    console.print(f"wrote {path}")


if __name__ == "__main__":
    main()
