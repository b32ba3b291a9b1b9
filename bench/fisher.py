"""FisherRF cost: Hessian diagonal per candidate view, and scoring 10 candidates with 8 training views.

    python -m bench.fisher [--quick] [--threads 2]

Methods, measured in the same run on bench.raster's scenes (float32):
  gram           everything in the compiled kernel: native projection and binning, the Gram mode,
                 diag(J^T G J) with the projection Jacobian in C (fisher.hessian.gram_hessian)
  gram+sh3       what the runtime pays per candidate: the candidate's parameters from a Gaussians model
                 with SH degree 3 (view colours and the SH Jacobian, GaussianParams.from_model) and the
                 gram Hessian with every SH coefficient column (the issue-16 target figure)
  exact-torch    the same exact diagonal from nbs_edge.fisher.gram.gram_torch (pure torch)
  hutchinson-S   S Rademacher probes per output through rasterize(backend="auto") (the C kernel)
Scoring: H_train of 8 views accumulated first (not timed), then FisherStrategy.select over 10
candidate views (fisher-combined, exact method: gram if built, else exact-torch) is timed, as the runtime
runs it (SH degree 3 model, each candidate's parameters from the model: score_10_candidates_s) and with
fixed view colours (no SH columns: score_10_candidates_plain_s).
The depth Hessian is of the alpha-normalised depth D / alpha (FisherConfig.depth_target default).
Threads: the kernel's OpenMP team on all cores (--threads), torch on 1 (the runtime's setting).
Writes bench/results/fisher.json:
  {"per_view": [{"method", "gaussians", "width", "height", "ms_per_view", "runs"}...],
   "score_10_candidates_s": median, "score_10_candidates_plain_s": median, "score_method": ..., "absent": [...],
   "commit": ..., "load_avg_1min": ...}
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable

import torch
from rich.console import Console
from rich.table import Table

from bench.common import RESULTS_DIR, git_commit, median, set_threads, time_runs
from bench.raster import make_scene
from nbs_edge.fisher.hessian import compute_hessian, gram_available
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain, ScoreWeights
from nbs_edge.fisher.selection import FisherStrategy, SelectionContext
from nbs_edge.geometry import inverse, look_at
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.types import RasterCamera

CASES = [(10_000, 128, 128), (20_000, 160, 120)]
QUICK_CASES = [(2_000, 64, 64)]


def orbit(camera: RasterCamera, n: int, seed: int, centre_z: float = 3.0, max_deg: float = 15.0) -> list[RasterCamera]:
    """n cameras on a sphere through the bench camera, looking at the scene centre (0, 0, centre_z)."""
    g = torch.Generator().manual_seed(seed)
    cams = []
    for _ in range(n):
        yaw, pitch = (torch.rand(2, generator=g) * 2 - 1) * math.radians(max_deg)
        eye = (centre_z * math.sin(yaw), centre_z * math.sin(pitch), centre_z * (1 - math.cos(yaw) * math.cos(pitch)))
        T = look_at(eye, (0.0, 0.0, centre_z), up=(0.0, -1.0, 0.0))
        cams.append(RasterCamera(viewmat=torch.tensor(inverse(T), dtype=torch.float32), K=camera.K,
                                 width=camera.width, height=camera.height))
    return cams


def exact_method() -> str:
    return "gram" if gram_available() else "exact"


def sh_model(means, quats, scales, opac, colors, degree: int = 3, seed: int = 0) -> Gaussians:
    """The scene as a Gaussians model with SH bands up to ``degree`` (random higher-band coefficients)."""
    model = Gaussians.create(means, scales, quats, opac, colors, sh_degree=degree)
    with torch.no_grad():
        model.params["shN"].normal_(0.0, 0.1, generator=torch.Generator().manual_seed(seed))
    return model


def per_candidate(model: Gaussians, degree: int) -> Callable[[RasterCamera], GaussianParams]:
    """The runtime's per-candidate parameters (fisher.view_selector): view colours and SH Jacobian from ``model``."""
    return lambda cam: GaussianParams.from_model(model, cam, degree)


def time_scoring(strategy: FisherStrategy, params_for, cam: RasterCamera, runs: int) -> float:
    """Median seconds of FisherStrategy.select over 10 candidates against H_train of 8 views (not timed)."""
    h_train = None
    for view in orbit(cam, 8, seed=1):
        h = strategy.hessian(params_for(view), view)
        if h_train is None:
            h_train = HTrain(h.num_gaussians, int(h.rgb.shape[1]))
        h_train.add(h)
    ctx = SelectionContext(params=params_for, h_train=h_train)
    candidates = orbit(cam, 10, seed=2)
    return median([t / 1e3 for t in time_runs(lambda: strategy.select(candidates, ctx), runs=runs, warmup=1)])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one small scene, few runs (under a minute)")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    threads = set_threads(args.threads)
    torch.set_num_threads(1)  # the runtime's setting: torch 1 thread, the kernel on all cores
    from nbs_edge.splat import kernel

    kernel.set_kernel_threads(threads)
    console = Console()
    cases = QUICK_CASES if args.quick else CASES
    slow_runs, fast_runs = (2, 3) if args.quick else (3, 21)  # the compiled paths are cheap: more runs
    methods = [("gram", "gram", 0), ("gram+sh3", "gram", 0), ("exact-torch", "exact", 0),
               ("hutchinson-8", "hutchinson", 8), ("hutchinson-32", "hutchinson", 32)]
    absent = [] if gram_available() else ["gram", "gram+sh3"]
    rows: list[dict] = []
    table = Table(title=f"FisherRF Hessian per view, {threads} threads (median ms)")
    for col in ("method", "gaussians", "image", "ms/view", "vs hutchinson-8"):
        table.add_column(col, justify="right")
    for n, w, h in cases:
        (means, quats, scales, opac, colors), cam = make_scene(n, w, h)
        params = GaussianParams(means, quats, scales, opac, colors)
        params_for = per_candidate(sh_model(means, quats, scales, opac, colors), 3)
        case_rows = []
        for label, method, probes in methods:
            if label in absent:
                case_rows.append({"method": label, "gaussians": n, "width": w, "height": h, "ms_per_view": None,
                                  "absent": True})
                continue
            console.print(f"[dim]{label}: {n} Gaussians, {w}x{h} ...[/dim]")
            gen = torch.Generator().manual_seed(0)
            if label == "gram+sh3":
                def one(c=cam, pf=params_for) -> None:
                    compute_hessian(pf(c), c, "gram")
            else:
                def one(m=method, s=probes, p=params, c=cam, g=gen) -> None:
                    compute_hessian(p, c, m, probes=s, generator=g)
            runs = fast_runs if method == "gram" else slow_runs
            times = time_runs(one, runs=runs, warmup=1)
            case_rows.append({"method": label, "gaussians": n, "width": w, "height": h,
                              "ms_per_view": round(median(times), 1), "runs": len(times)})
        base = next(r["ms_per_view"] for r in case_rows if r["method"] == "hutchinson-8")
        for r in case_rows:
            ms = r["ms_per_view"]
            table.add_row(r["method"], str(n), f"{w}x{h}", "absent" if ms is None else f"{ms:.1f}",
                          "" if ms is None else f"{ms / base:.2f}x")
        rows += case_rows
    console.print(table)

    n, w, h = cases[0]
    (means, quats, scales, opac, colors), cam = make_scene(n, w, h)
    strategy = FisherStrategy(ScoreWeights.preset("combined"), method=exact_method(), name="fisher-combined")
    console.print(f"[dim]scoring 10 candidates against H_train of 8 views ({strategy.method}) ...[/dim]")
    score_runs = 1 if args.quick else 5
    score_sh = time_scoring(strategy, per_candidate(sh_model(means, quats, scales, opac, colors), 3), cam,
                            score_runs)
    plain = GaussianParams(means, quats, scales, opac, colors)
    score_plain = time_scoring(strategy, lambda _cam: plain, cam, score_runs)
    result = {"per_view": rows, "score_10_candidates_s": round(score_sh, 3),
              "score_10_candidates_plain_s": round(score_plain, 3), "score_sh_degree": 3,
              "score_method": strategy.method, "score_gaussians": n, "score_width": w, "score_height": h,
              "threads": threads, "absent": absent, "quick": args.quick, "depth_target": strategy.depth_target,
              "commit": git_commit(), "load_avg_1min": round(os.getloadavg()[0], 2)}
    g10 = next((r["ms_per_view"] for r in rows if r["method"] == "gram+sh3" and r["gaussians"] == 10_000), None)
    if g10 is not None:
        s10 = result["score_10_candidates_s"]
        console.print(f"targets: <= 25 ms per candidate at 10k/128x128 with SH degree 3: {g10:.1f} ms "
                      f"({'met' if g10 <= 25 else 'NOT met'}); 10 candidates with 8 training views <= 0.3 s: "
                      f"{s10:.2f} s ({'met' if s10 <= 0.3 else 'NOT met'})")
    console.print(f"score 10 candidates ({strategy.method}, {n} Gaussians, {w}x{h}, H_train of 8 views): "
                  f"{result['score_10_candidates_s']:.2f} s with SH degree 3, "
                  f"{result['score_10_candidates_plain_s']:.2f} s with fixed view colours")
    if absent:
        console.print(f"[yellow]absent: {', '.join(absent)} (the compiled kernel has no Gram mode yet)[/yellow]")
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / "fisher.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(path)
    console.print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
