"""The paper's offline FisherRF table: which next-best-view strategy gives the best held-out views.

    python -m bench.nbv [--split dev|test] [--seeds ...] [--scenes bunny table procedural] [--methods ...]
                        [--quick] [--steps S] [--views-to-add N] [--sims v2|v1] [--hessian auto|exact|gram]
                        [--jobs 2 | --ray ADDRESS|auto] [--resume] [--name N]
    python -m bench.nbv --lambda-sweep [--split dev] ...   (lambda 1e-6..1e-1 x both reductions, fisher-depth)
    python -m bench.nbv --report bench/results/nbv.json     (re-render the tables, marking a stale file)

Protocol (issue 15): scene seeds 100-199 are for development and parameter choice (``--split dev``, the
default: seeds 100-102), seeds 0-7 are the test set, used only for the committed tables (``--split test``);
seeds outside a split's range are refused. Per scene and seed (bench/nbv_setup.py): a posed sim capture
(poses on the paper's sphere that the Gen3 reaches, sim sensors and priors of ``--sims``) is split into 6
random initial views and a pool of 34; 34 held-out views are exact renders from eval poses, never trained
on. Every method gets the same initial views, initial Gaussians, pool, offers (10 untaken pool views per
round, a permutation fixed by seed and round), steps and seeds; a round adds the chosen view (no reset).
Offline: no camera optimisation, no reported-pose noise. Paired differences fisher-depth - {random,
farthest, fisher-rgb} per scene with paired-t 95 % CIs.

Runs go through bench.sweep (a local pool of ``--jobs`` processes, or Ray tasks with ``--ray``), one record
per run in runs/sweeps/<name>/ (``--resume`` skips finished ones). Writes bench/results/<name>.{json,md,png}
with the commit, the full config and the command line.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, check_split_seeds, provenance  # noqa: E402
from bench.nbv_run import LAMBDAS, RESCORE_GRID, grid_key  # noqa: E402
from bench.nbv_setup import Sizes, bench_config  # noqa: E402
from bench.nbv_stats import (  # noqa: E402
    METHODS,
    PAIRS,
    cache_savings,
    dominated_share,
    paired,
    ranking_study,
    summarise,
    write_lambda_markdown,
    write_markdown,
    write_plot,
)
from bench.sweep import SweepError, Task, make_executor, run_sweep  # noqa: E402
from nbs_edge.errors import ConfigError  # noqa: E402

SCENES = ["bunny", "table", "procedural"]
SPLITS = {"dev": range(100, 200), "test": range(0, 8)}
DEFAULT_SEEDS = {"dev": [100, 101, 102], "test": list(range(8))}
FULL = Sizes()
QUICK = Sizes(width=48, height=36, capture_views=16, eval_views=6, candidates=4, views_to_add=2, select_every=40,
              steps=120, max_gaussians=1500)


def check_seeds(split: str, seeds: list[int]) -> None:
    """ConfigError unless every seed belongs to the split (dev 100-199, test 0-7)."""
    check_split_seeds("nbv", SPLITS, split, seeds)


def make_tasks(scenes: list[str], seeds: list[int], methods: list[str], sizes: Sizes, hessian: str, sims: str,
               threads: int, lambda_sweep: bool = False, time_rebuild: bool = False) -> list[Task]:
    """The grid as sweep tasks, bunny first (a cut-short run still answers bunny)."""
    tasks = []
    sz = asdict(sizes)
    for scene in scenes:
        for seed in seeds:
            if lambda_sweep:
                for lam, red in RESCORE_GRID:
                    kw = {"scene": scene, "seed": seed, "method": methods[0], "sizes": sz, "hessian": hessian,
                          "sims": sims, "fisher": {"lambda_": lam, "reduction": red}}
                    tasks.append(Task(f"{scene}/s{seed}/{methods[0]}/{grid_key(lam, red)}", "bench.nbv_run:run_task",
                                      kw, threads))
                continue
            for m in methods:
                kw = {"scene": scene, "seed": seed, "method": m, "sizes": sz, "hessian": hessian, "sims": sims,
                      "time_rebuild": time_rebuild}
                tasks.append(Task(f"{scene}/s{seed}/{m}", "bench.nbv_run:run_task", kw, threads))
    return tasks


def result_document(runs: list[dict], sizes: Sizes, seeds: list[int], meta: dict) -> dict:
    """The nbv.json document (issue 15 schema) plus the protocol, the study figures and the runs."""
    scenes = summarise(runs)
    pairs = {s: {f"{a}-vs-{b}": p for a, b in PAIRS if (p := paired(runs, s, a, b)) is not None} for s in scenes}
    return {"scenes": scenes, "paired": pairs, "seeds": seeds, "heldout": sizes.eval_views, "width": sizes.width,
            "height": sizes.height, "steps": sizes.steps, "initial_views": sizes.initial_views,
            "views_to_add": sizes.views_to_add, "select_every": sizes.select_every, "candidates": sizes.candidates,
            "pool_views": sizes.capture_views - sizes.initial_views,
            "offline": {"camera_opt": False, "pose_noise": False}, "dominated": dominated_share(runs),
            "h_train_cache": cache_savings(runs), **meta, "runs": runs}


def lambda_document(runs: list[dict], sizes: Sizes, seeds: list[int], meta: dict) -> dict:
    """Ranking (tau vs the default) and held-out PSNR per (lambda, reduction)."""
    study = ranking_study(runs)
    default = (1e-6, "per_parameter")
    tagged = [{**r, "method": grid_key(r["fisher"]["lambda_"], r["fisher"]["reduction"])} for r in runs]
    for key, row in study.items():
        rs = [r for r in tagged if r["method"] == key]
        row["psnr"] = float(np.mean([r["psnr"] for r in rs])) if rs else None
        row["psnr_std"] = float(np.std([r["psnr"] for r in rs])) if rs else None
        if key != grid_key(*default):
            per_scene = [paired(tagged, s, key, grid_key(*default)) for s in {r["scene"] for r in tagged}]
            diffs = [p for p in per_scene if p]
            row["vs_default"] = diffs[0] if len(diffs) == 1 else _pool_pairs(tagged, key, grid_key(*default))
        row["dominated"] = dominated_share([r for r in tagged if r["method"] == key]).get(key)
    return {"grid": study, "seeds": seeds, "scenes_list": sorted({r["scene"] for r in runs}), "width": sizes.width,
            "height": sizes.height, "steps": sizes.steps, "lambdas": list(LAMBDAS), **meta, "runs": runs}


def _pool_pairs(runs: list[dict], a: str, b: str) -> dict | None:
    """Paired difference over (scene, seed) pairs of every scene together."""
    merged = [{**r, "scene": "all", "seed": (r["scene"], r["seed"])} for r in runs]
    return paired(merged, "all", a, b)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=list(SPLITS), default="dev")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--scenes", nargs="+", default=None, choices=SCENES, help="default: all (--quick: bunny)")
    ap.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    ap.add_argument("--quick", action="store_true", help="tiny images and schedule (same code path)")
    ap.add_argument("--steps", type=int, default=None, help="total steps (select_every scales along)")
    ap.add_argument("--views-to-add", type=int, default=None, help="views added (select_every = steps // (n + 1))")
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--heldout", type=int, default=None)
    ap.add_argument("--hessian", default="auto", choices=["auto", "exact", "gram", "hutchinson"])
    ap.add_argument("--sims", default="v2", choices=["v1", "v2"], help="sim sensor and prior models")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per run")
    ap.add_argument("--jobs", type=int, default=2, help="local worker processes")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run as Ray tasks on this cluster (or 'auto')")
    ap.add_argument("--resume", action="store_true", help="skip runs whose record exists")
    ap.add_argument("--lambda-sweep", action="store_true", help="lambda x reduction study of the first method")
    ap.add_argument("--time-rebuild", action="store_true", help="also time an H_train rebuild every round")
    ap.add_argument("--name", default=None, help="results file stem")
    ap.add_argument("--report", default=None, metavar="JSON", help="re-render the markdown of a results file")
    return ap.parse_args(argv)


def sizes_of(args: argparse.Namespace) -> Sizes:
    sizes = QUICK if args.quick else FULL
    d = asdict(sizes)
    if args.steps:
        d["select_every"] = max(1, args.steps * sizes.select_every // sizes.steps)
        d["steps"] = args.steps
    if args.views_to_add:
        d["views_to_add"] = args.views_to_add
        d["select_every"] = d["steps"] // (args.views_to_add + 1)
    for k in ("width", "height"):
        if getattr(args, k):
            d[k] = getattr(args, k)
    if args.heldout:
        d["eval_views"] = args.heldout
    return Sizes(**d)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    console = Console()
    if args.report:
        doc = json.loads(Path(args.report).read_text())
        out = Path(args.report).with_suffix(".md")
        (write_lambda_markdown if "grid" in doc else write_markdown)(doc, out)
        console.print(f"wrote {out}")
        return
    try:
        seeds = args.seeds if args.seeds is not None else DEFAULT_SEEDS[args.split][:1 if args.quick else None]
        args.scenes = args.scenes or (["bunny"] if args.quick else SCENES)
        check_seeds(args.split, seeds)
        if args.lambda_sweep and args.split != "dev":
            raise ConfigError("nbv: --lambda-sweep chooses parameters: dev seeds only")
        methods = args.methods if not args.lambda_sweep else [m for m in args.methods if m.startswith("fisher")][:1]
        if args.lambda_sweep and args.methods == METHODS:
            methods = ["fisher-depth"]
        executor = make_executor(args.ray, args.jobs)
    except (ConfigError, SweepError) as exc:
        console.print(f"[red]{exc}[/red]")
        raise SystemExit(2) from None
    sizes = sizes_of(args)
    name = args.name or ("nbv_lambda" if args.lambda_sweep else ("nbv" if args.split == "test" else "nbv_dev"))
    if args.quick and not args.name:
        name += "_quick"
    tasks = make_tasks(args.scenes, seeds, methods, sizes, args.hessian, args.sims, args.threads,
                       args.lambda_sweep, args.time_rebuild)
    cfg = bench_config(args.scenes[0], sizes, args.hessian, seeds[0], args.sims).model_dump(mode="json",
                                                                                            by_alias=True)
    meta = {"split": args.split, "sims": args.sims, "hessian": args.hessian, "threads": args.threads,
            "executor": "ray" if args.ray else f"local x{args.jobs}",
            **provenance(["bench.nbv", *(sys.argv[1:] if argv is None else argv)],
                         {"sizes": asdict(sizes), "methods": methods, "scenes": args.scenes, "bench_config": cfg})}
    t0 = time.perf_counter()
    with Progress(console=console) as bar:
        task_bar = bar.add_task(name, total=len(tasks))

        def show(rec: dict, resumed: bool) -> None:
            r = rec["result"]
            tag = " (resumed)" if resumed else f" ({rec['seconds']:.0f} s)"
            bar.console.print(f"{rec['key']:44s} PSNR {r['psnr']:.2f} SSIM {r['ssim']:.3f} picks {r['picks']}{tag}")
            bar.advance(task_bar)

        records = run_sweep(tasks, Path("runs/sweeps") / name, executor, args.resume, show)
    runs = [r["result"] for r in records]
    meta["minutes"] = (time.perf_counter() - t0) / 60
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    if args.lambda_sweep:
        doc = lambda_document(runs, sizes, seeds, {**meta, "method": methods[0]})
        (RESULTS_DIR / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
        write_lambda_markdown(doc, RESULTS_DIR / f"{name}.md")
    else:
        doc = result_document(runs, sizes, seeds, meta)
        (RESULTS_DIR / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
        write_markdown(doc, RESULTS_DIR / f"{name}.md")
        write_plot(doc, RESULTS_DIR / f"{name}.png")
        for scene, pairs in doc["paired"].items():
            for label, p in pairs.items():
                ci = p["ci95"]
                ci_s = "n/a" if ci is None else f"[{ci[0]:+.2f}, {ci[1]:+.2f}]"
                console.print(f"{scene}: {label} = [bold]{p['mean_db']:+.2f} dB[/] 95 % CI {ci_s} ({p['wins']}/{p['n']})")
    console.print(f"{meta['minutes']:.1f} min; wrote {RESULTS_DIR / name}.{{json,md}}")


if __name__ == "__main__":
    main()
