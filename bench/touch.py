"""Next Best Touch benchmarks: the full protocol (``bench/results/touch.json``), and ``--quick``: one selection's cost.

    python -m bench.touch [--split dev|test] [--seeds ...] [--scenes mirror-like bunny] [--touches 10]
                          [--param KEY=VALUE ...] [--small] [--jobs 2 | --ray ADDRESS|auto] [--resume] [--name N]
    python -m bench.touch --report bench/results/touch.json      (re-render the Markdown, marking a stale file)
    python -m bench.touch --quick [--threads N] [--gaussians 10000] [--candidates 20]

Protocol (issue 13, bench/touch_run.py): per scene and seed a fixed vision phase (the same views, model and
steps for every method), then ``--touches`` touches by ``none`` / ``random-touch`` / ``fisher-touch`` with the
same steps; held-out D-ABS-O and PSNR, the surface error against the object's true surface samples, the
top-quartile fraction of the touches; paired differences with 95 % CIs, a Markdown table and a PNG (touch
locations over the pre-touch error map). Seeds 100-199 are for development and parameter choice (``--split
dev``, the default: seeds 100-101), seeds 0-7 the test set (``--split test``) for the committed results;
seeds outside a split are refused, and so are ``--param`` overrides on the test split (its parameters are
``PARAMS``, chosen on dev seeds). Runs go through bench.sweep (a local pool of ``--jobs`` processes, or Ray), one
record per (scene, seed) in runs/sweeps/<name>/ (``--resume`` skips finished ones); results carry the commit,
the config and the command line.

``--quick``: the cost of one touch selection. Model: the sim bunny (scene ``bunny``, seed 0) covered by flat
Gaussians (80 % on the object, object logit +4; 20 % on the table around it, logit -4), H_train of 6 vision
views around it (not timed). Candidates: ``TouchPlanner.generate`` (IK reachability; timed apart, it is not
part of the selection). Figure: ``FisherTouchStrategy.select`` over the candidates, no budget (every candidate
scored), the median of alternating runs. Baseline, in the same run: the same pulled-back touch cameras scored
by the view scorer, ``fisher.selection.FisherStrategy`` with depth-only weights and the object mask on the whole
model (RGB + object channel); its scores must equal the touch scorer's. Target: 20 candidates within 1 s at 10k
Gaussians. Writes ``bench/results/touch_selection.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP workers stall IK on busy cores

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from bench.common import (
    RESULTS_DIR,
    check_split_seeds,
    git_commit,
    median,
    provenance,
    set_threads,
    write_results,
)
from bench.nbv import SPLITS as NBV_SPLITS
from bench.nbv_setup import bench_config
from bench.sweep import SweepError, Task, make_executor, run_sweep
from bench.touch_run import TouchSizes, touch_config
from bench.touch_stats import must_reach, paired_all, summarise, write_markdown, write_plot
from nbs_edge.config import FisherConfig, NbsConfig
from nbs_edge.errors import ConfigError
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


SCENES = ["mirror-like", "bunny"]
SPLITS = NBV_SPLITS  # dev 100-199, test 0-7: the protocol of bench.nbv and bench.fewshot
DEFAULT_SEEDS = {"dev": [100, 101], "test": list(NBV_SPLITS["test"])}
PARAMS: dict = {}  # chosen on dev seeds (bench/results/touch_notes.md); the test split runs with these
SMALL = {"width": 64, "height": 48, "vision_views": 6, "eval_views": 10, "vision_steps": 300, "select_touch_every": 40,
         "tail_steps": 80, "candidates": 10, "max_gaussians": 2000}


def parse_param(text: str) -> tuple[str, float | int | str]:
    key, sep, value = text.partition("=")
    if not sep:
        raise ConfigError(f"touch: --param wants KEY=VALUE, got {text!r}")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def check_seeds(split: str, seeds: list[int]) -> None:
    """ConfigError unless every seed belongs to the split (dev 100-199, test 0-7)."""
    check_split_seeds("touch", SPLITS, split, seeds)


def result_document(records: list[dict], seeds: list[int], sizes: TouchSizes, meta: dict) -> tuple[dict, dict]:
    """(the touch.json document, the error maps for the figure) from the sweep records."""
    runs = [r for rec in records for r in rec["result"]["runs"]]
    pairs = paired_all(runs)
    pre: dict[str, dict] = {}
    maps: dict[str, dict] = {}
    for rec in records:
        res = rec["result"]
        pre.setdefault(res["scene"], []).append(res["pre_touch"])
        if res["scene"] not in maps:
            maps[res["scene"]] = {**res["error_map"], "seed": res["seed"],
                                  "touch_uv": {r["method"]: r["touch_uv"] for r in res["runs"]}}
    pre_mean = {s: {k: float(np.nanmean([p[k] for p in ps])) for k in ("d_abs_o", "psnr", "surface_err_m")}
                for s, ps in pre.items()}
    doc = {"scenes": summarise(runs), "seeds": seeds, "touches": sizes.touches, "commit": meta.pop("commit"),
           "paired": pairs, "must_reach": must_reach(pairs), "pre_touch": pre_mean, "sizes": asdict(sizes), **meta,
           "runs": runs, "task_seconds": [rec["seconds"] for rec in records]}
    return doc, maps


def full(args: argparse.Namespace, argv: list[str] | None, console: Console) -> None:
    try:
        seeds = args.seeds if args.seeds is not None else DEFAULT_SEEDS[args.split]
        check_seeds(args.split, seeds)
        overrides = dict(parse_param(p) for p in args.param)
        if overrides and args.split == "test":
            raise ConfigError("touch: --param chooses parameters: dev seeds only (the test split runs PARAMS)")
        executor = make_executor(args.ray, args.jobs)
    except (ConfigError, SweepError) as exc:
        console.print(f"[red]{exc}[/red]")
        raise SystemExit(2) from None
    params = {**PARAMS, **overrides}
    sizes = TouchSizes(**{**(SMALL if args.small else {}), "touches": args.touches})
    name = args.name or ("touch" if args.split == "test" else "touch_dev")
    tasks = [Task(f"{scene}/s{seed}", "bench.touch_run:run_task",
                  {"scene": scene, "seed": seed, "sizes": asdict(sizes), "params": params}, args.threads)
             for scene in args.scenes for seed in seeds]
    bench_cfg = touch_config(bench_config(args.scenes[0], sizes.nbv_sizes(), "auto", seeds[0]), params)
    prov = provenance(["bench.touch", *(sys.argv[1:] if argv is None else argv)],
                      {"sizes": asdict(sizes), "params": params, "scenes": args.scenes,
                       "bench_config": bench_cfg.model_dump(mode="json", by_alias=True)})
    meta = {"split": args.split, "params": params, "threads": args.threads,
            "executor": "ray" if args.ray else f"local x{args.jobs}", **prov}
    t0 = time.perf_counter()
    with Progress(console=console) as bar:
        task_bar = bar.add_task(name, total=len(tasks))

        def show(rec: dict, resumed: bool) -> None:
            res = rec["result"]
            d = {r["method"]: r["d_abs_o"] * 1e3 for r in res["runs"]}
            tag = " (resumed)" if resumed else f" ({rec['seconds']:.0f} s)"
            bar.console.print(f"{rec['key']:24s} D-ABS-O mm " + " ".join(f"{m} {v:.2f}" for m, v in d.items()) + tag)
            bar.advance(task_bar)

        records = run_sweep(tasks, Path("runs/sweeps") / name, executor, args.resume, show)
    meta["minutes"] = (time.perf_counter() - t0) / 60
    doc, maps = result_document(records, seeds, sizes, meta)
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(nan_to_none(doc), indent=1, allow_nan=False) + "\n")
    write_markdown(doc, RESULTS_DIR / f"{name}.md")
    write_plot(doc, maps, RESULTS_DIR / f"{name}.png")
    for label, v in doc["must_reach"].items():
        console.print(f"{label}: {v}")
    console.print(f"{meta['minutes']:.1f} min; wrote {RESULTS_DIR / name}.{{json,md,png}}")


def nan_to_none(v):
    """``v`` with NaN / inf floats as None and numpy scalars as Python ones (strict JSON: ``null``)."""
    if isinstance(v, dict):
        return {k: nan_to_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [nan_to_none(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def read_document(path: Path) -> dict:
    """A touch.json document with its summary figures' nulls back as NaN (what ``write_markdown`` expects)."""
    doc = json.loads(path.read_text())
    for section in (doc.get("scenes", {}), doc.get("pre_touch", {})):
        for methods in section.values():
            for k, v in methods.items():
                if isinstance(v, dict):
                    methods[k] = {m: math.nan if x is None else x for m, x in v.items()}
                elif v is None:
                    methods[k] = math.nan
    return doc


def main(argv: list[str] | None = None) -> dict | None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="touch selection cost only")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (--quick: all cores; runs: 1)")
    ap.add_argument("--gaussians", type=int, default=10_000)
    ap.add_argument("--candidates", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--split", choices=list(SPLITS), default="dev")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--scenes", nargs="+", default=SCENES, choices=SCENES)
    ap.add_argument("--touches", type=int, default=10)
    ap.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for a dev study, e.g. train.losses.touch_depth=10")
    ap.add_argument("--small", action="store_true", help="smaller images and schedule (dev studies)")
    ap.add_argument("--jobs", type=int, default=2, help="local worker processes")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run as Ray tasks on this cluster (or 'auto')")
    ap.add_argument("--resume", action="store_true", help="skip (scene, seed) runs whose record exists")
    ap.add_argument("--name", default=None, help="results file stem")
    ap.add_argument("--report", default=None, metavar="JSON", help="re-render the Markdown of a results file")
    args = ap.parse_args(argv)
    console = Console()
    if args.report:
        doc = read_document(Path(args.report))
        out = Path(args.report).with_suffix(".md")
        write_markdown(doc, out)
        console.print(f"wrote {out}")
        return None
    if not args.quick:
        args.threads = args.threads or 1
        full(args, argv, console)
        return None
    result = quick(args, console)
    console.print(f"wrote {write_results('touch_selection', [result])}")
    return result


if __name__ == "__main__":
    main()
