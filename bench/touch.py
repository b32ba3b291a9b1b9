"""Next Best Touch benchmarks. ``--quick``: the cost of one touch selection.

    python -m bench.touch --quick [--threads N] [--gaussians 10000] [--candidates 20]

Model: the sim bunny (scene ``bunny``, seed 0) covered by flat Gaussians (80 % on the object, object
logit +4; 20 % on the table around it, logit -4), H_train of 6 vision views around it (not timed).
Candidates: ``TouchPlanner.generate`` (IK reachability; timed apart, it is not part of the selection).
Figure: ``FisherTouchStrategy.select`` over the candidates, no budget (every candidate scored), the
median of alternating runs. Baseline, in the same run: the same pulled-back touch cameras scored by
the view scorer, ``fisher.selection.FisherStrategy`` with depth-only weights and the object mask on
the whole model (RGB + object channel); its scores must equal the touch scorer's. Target: 20
candidates within 1 s at 10k Gaussians.

Writes ``bench/results/touch_selection.json`` (one row: figures, commit, load average). The full protocol of
``python -m bench.touch`` (scenes x strategies x seeds, ``bench/results/touch.json``) is not built yet.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from bench.common import median, set_threads, write_results
from nbs_edge.config import FisherConfig, NbsConfig
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.fisher.selection import FisherStrategy, SelectionContext
from nbs_edge.geometry import inverse, look_at
from nbs_edge.planning.kinematics import Gen3Kinematics
from nbs_edge.sims.scenes import build_scene
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.types import RasterCamera
from nbs_edge.touch.candidates import TouchPlanner, object_probability, object_surface
from nbs_edge.touch.selection import DEPTH_ONLY, FisherTouchStrategy
from nbs_edge.touch.supervision import z_to_normal_quats

TARGET_S = 1.0


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=os.path.dirname(__file__)).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=os.path.dirname(__file__)).stdout.strip()
        return out + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """n area-uniform surface points [n, 3], their face normals [n, 3] and the mesh area (m^2)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    f = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[f]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, cross[f] / np.linalg.norm(cross[f], axis=1, keepdims=True), float(area.sum())


def bunny_model(n: int, cfg: NbsConfig, seed: int = 0) -> Gaussians:
    """n flat Gaussians: 80 % on the sim bunny (object), 20 % on the table within 15 cm of it."""
    rng = np.random.default_rng(seed)
    scene = build_scene("bunny", seed, cfg.scene.object_center)
    bunny = next(o for o in scene.objects if o.is_target)
    n_obj = int(0.8 * n)
    pts, nrm, area = sample_mesh(bunny.vertices, bunny.faces, n_obj, rng)
    sigma = 0.6 * np.sqrt(area / n_obj)
    c = scene.object_center
    xy = c[:2] + rng.uniform(-0.15, 0.15, (n - n_obj, 2))
    table = np.c_[xy, np.full(n - n_obj, scene.table_height)]
    means = np.concatenate([pts, table])
    normals = np.concatenate([nrm, np.tile([0.0, 0.0, 1.0], (n - n_obj, 1))])
    scales = np.tile([sigma, sigma, 0.1 * sigma], (n, 1))
    logits = np.concatenate([np.full(n_obj, 4.0), np.full(n - n_obj, -4.0)])[:, None]
    colors = rng.uniform(0.2, 0.9, (n, 3))
    return Gaussians.create(torch.tensor(means), torch.tensor(scales), torch.tensor(z_to_normal_quats(normals)),
                            0.8, torch.tensor(colors), torch.tensor(logits), sh_degree=0)


def vision_h_train(model: Gaussians, cfg: NbsConfig, strategy: FisherStrategy, views: int = 6) -> HTrain:
    """H_train of ``views`` camera views on a ring 35 cm around the object (the vision phase)."""
    cam = cfg.camera
    K = torch.tensor([[cam.width, 0.0, cam.width / 2], [0.0, cam.width, cam.height / 2], [0.0, 0.0, 1.0]])
    c = np.asarray(cfg.scene.object_center)
    h_train: HTrain | None = None
    for k in range(views):
        a = 2 * np.pi * k / views
        T = look_at(c + 0.35 * np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, 0.6]), c)
        view = RasterCamera(torch.from_numpy(inverse(T)).float(), K, cam.width, cam.height)
        h = strategy.hessian(GaussianParams.from_model(model, view, rgb_only=False), view)
        h_train = h_train or HTrain(model.num_gaussians, h.rgb.shape[1])
        h_train.add(h)
    assert h_train is not None
    return h_train


def quick(args: argparse.Namespace, console: Console) -> dict:
    cfg = NbsConfig()
    cfg.touch.candidates = args.candidates
    threads = set_threads(args.threads)
    fisher = FisherConfig()
    model = bunny_model(args.gaussians, cfg)
    view_scorer = FisherStrategy(DEPTH_ONLY, fisher.lambda_, fisher.reduction, fisher.variant, fisher.method,
                                 name="fisher-depth (view path)")
    console.print(f"[dim]{model.num_gaussians} Gaussians; H_train of 6 views ...[/dim]")
    h_train = vision_h_train(model, cfg, view_scorer)
    console.print("[dim]touch candidates (IK reachability) ...[/dim]")
    t0 = time.perf_counter()
    planner = TouchPlanner.from_config(cfg, Gen3Kinematics.from_config(cfg))
    surface = object_surface(model, cfg.touch.min_opacity)
    cands = planner.generate(surface, rng=np.random.default_rng(0))
    candidates_s = time.perf_counter() - t0
    if not cands:
        raise SystemExit("bench.touch: no reachable touch candidate on the bunny")
    touch = FisherTouchStrategy(cfg.touch, fisher)
    object_prob = object_probability(model)
    ctx = SelectionContext(params=lambda c: GaussianParams.from_model(model, c, rgb_only=False), h_train=h_train,
                           object_prob=object_prob)
    touch_s, base_s = [], []
    sel = ref = None
    for _ in range(args.runs):  # alternate candidate and baseline: a loaded machine slows both alike
        t = time.perf_counter()
        sel = touch.select(cands, model, h_train)
        touch_s.append(time.perf_counter() - t)
        cams = [c for c in sel.cameras if c is not None]
        t = time.perf_counter()
        ref = view_scorer.select(cams, ctx)
        base_s.append(time.perf_counter() - t)
    assert sel is not None and ref is not None
    scored = [s for s in sel.scores if np.isfinite(s)]
    rel = float(np.max(np.abs(np.array(scored) - np.array(ref.scores)) / np.maximum(np.abs(ref.scores), 1e-300)))
    t_med, b_med = median(touch_s), median(base_s)
    result = {
        "gaussians": model.num_gaussians, "candidates": len(cands), "scored": sel.n_scored,
        "method": touch._fisher.resolve_method(GaussianParams(model.means, model.quats, model.scales,
                                                               model.opacities, model.means.new_zeros(len(model), 1))),
        "touch_camera": f"{cfg.touch.camera_size_px}x{cfg.touch.camera_size_px}",
        "selection_s": round(t_med, 3), "baseline_view_scorer_s": round(b_med, 3),
        "ratio_to_baseline": round(t_med / b_med, 3), "target_s": TARGET_S, "within_target": t_med <= TARGET_S,
        "max_rel_score_diff": rel, "mean_pullback_m": float(np.nanmean(sel.pullback_m)),
        "candidate_generation_s": round(candidates_s, 2), "runs": args.runs, "threads": threads,
        "loadavg_1m": round(os.getloadavg()[0], 2), "commit": git_commit(),
    }
    table = Table(title=f"touch selection, {result['gaussians']} Gaussians, {len(cands)} candidates, "
                        f"{threads} threads (median of {args.runs})")
    for col in ("", "s", "vs baseline"):
        table.add_column(col, justify="right")
    table.add_row("fisher-touch select", f"{t_med:.3f}", f"{t_med / b_med:.2f}x")
    table.add_row("baseline: view scorer, same cameras", f"{b_med:.3f}", "1.00x")
    table.add_row("candidate generation (IK, not in the figure)", f"{candidates_s:.2f}", "")
    console.print(table)
    verdict = "[green]within[/green]" if t_med <= TARGET_S else "[red]over[/red]"
    console.print(f"touch selection: {t_med:.3f} s for {len(cands)} candidates, {verdict} the {TARGET_S:.0f} s "
                  f"target; scores equal the baseline's to {rel:.1e} (relative); load {result['loadavg_1m']}")
    return result


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="touch selection cost only (the full protocol is not built)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--gaussians", type=int, default=10_000)
    ap.add_argument("--candidates", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    if not args.quick:
        ap.error("the full touch protocol (scenes x strategies x seeds) is not built yet; use --quick")
    console = Console()
    result = quick(args, console)
    console.print(f"wrote {write_results('touch_selection', [result])}")
    return result


if __name__ == "__main__":
    main()
