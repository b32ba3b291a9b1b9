"""The paper's offline FisherRF table: which next-best-view strategy gives the best held-out views.

    python -m bench.nbv [--quick] [--scenes bunny table] [--seeds 0 1 2] [--steps S] [--views-to-add N]
                        [--methods ...] [--jobs 2] [--hessian auto|exact|gram|hutchinson]

Per scene and seed (bench/nbv_setup.py): a posed sim capture (poses on the paper's sphere that the
Gen3 reaches, sim RGB-D sensor noise, sim mono-depth and mask priors) is split into 6 random
initial views and a candidate pool (the remaining captured views); held-out views are exact
renders from the capture's eval poses, never trained on. Every method starts from the same lifted
Gaussians, trains with every loss, and every ``select_every`` steps picks one view from the same
offer (the first 10 untaken pool views of a permutation fixed by seed and round) through the
supervisor's Selector; the view is added to the trainer (no reset). Offline: no camera
optimisation, no reported-pose noise. Held-out PSNR / SSIM / D-ABS at the end; mean and std over seeds.
Writes bench/results/nbv.{json,md,png} (``nbv_quick.*`` with --quick).

Sizing (the full run: 2 scenes x 5 methods x 3 seeds = 30 trainings in ~11 min on the shared
2-core box, 2 worker processes of 1 torch thread): 64x48 px, 600 steps, a view added every 120
steps (4 views: 6 -> 10), 10 candidates per selection from a pool of 34 captured views, 10
held-out views, at most 3000 Gaussians (the exact Hessians of every candidate and of every
training view dominate the cost: ~0.3-0.5 s each here at this size). ``--quick``: 48x36 px, 120 steps,
2 views added, 1 seed (~1 min).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, set_threads  # noqa: E402
from bench.nbv_setup import Sizes, Trial, build_trial  # noqa: E402
from nbs_edge.fisher.view_selector import ViewSelector  # noqa: E402
from nbs_edge.splat.metrics import evaluate  # noqa: E402
from nbs_edge.splat.threads import apply_thread_config  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402

METHODS = ["random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined"]
SCENES = ["bunny", "table"]
METRICS = ("psnr", "ssim", "d_abs", "d_abs_o")
PAPER_PSNR = {"random": 23.68, "farthest": None, "fisher-rgb": 24.36, "fisher-depth": 24.64, "fisher-combined": 24.73}
FULL = Sizes()
QUICK = Sizes(width=48, height=36, capture_views=16, eval_views=4, candidates=4, views_to_add=2, select_every=40,
              steps=120, max_gaussians=1500)


def run_method(trial: Trial, method: str, seed: int) -> dict:
    """Train from the trial's initial views, adding one selected pool view every select_every steps."""
    cfg = trial.cfg.model_copy(deep=True)
    cfg.fisher.strategy = method  # type: ignore[assignment]
    sizes = trial.sizes
    apply_thread_config(cfg.splat)
    trainer = Trainer(trial.initial_model(), list(trial.initial), cfg.train, cfg.splat, seed=seed)
    selector = ViewSelector(cfg.fisher, seed=seed)  # candidates come from the pool, not the planner
    taken: set[int] = set()
    picks: list[int] = []
    selection_s: list[float] = []
    offers: list[dict] = []
    t0 = time.perf_counter()
    for k, at_step in enumerate(sizes.selection_steps()):
        trainer.train(at_step - trainer.step_count)
        offer = trial.candidates(k, taken)
        if not offer:
            break
        sel = selector.select(trainer.snapshot(), list(trainer.views), [trial.pool[i].raster_camera for i in offer],
                              trainer.active_sh_degree())
        if sel.best is None:
            raise RuntimeError(f"{method}: no candidate could be scored at round {k}: {sel.errors}")
        best = offer[sel.best]
        offers.append({"offer": offer, "scores": [None if math.isnan(x) else x for x in sel.scores]})
        trainer.add_view(trial.pool[best])
        taken.add(best)
        picks.append(best)
        selection_s.append(sel.elapsed)
    trainer.train(sizes.steps - trainer.step_count)
    train_s = time.perf_counter() - t0
    m = evaluate(trainer.snapshot(), trial.heldout, None, None, trainer.backend)
    return {"scene": trial.scene, "method": method, "seed": seed, **{k: float(m[k]) for k in METRICS},
            "picks": picks, "selection_s": selection_s, "offers": offers, "views": len(trainer.views),
            "gaussians": trainer.model.num_gaussians, "seconds": train_s}


_TRIALS: dict[tuple, Trial] = {}


def run_task(scene: str, seed: int, method: str, sizes: Sizes, hessian: str) -> dict:
    """One (scene, seed, method) run; the trial is built once per worker process (it is deterministic)."""
    key = (scene, seed, sizes, hessian)
    if key not in _TRIALS:
        _TRIALS.clear()
        _TRIALS[key] = build_trial(scene, seed, sizes, hessian)
    return run_method(_TRIALS[key], method, seed)


class _Inline:
    """An executor that runs each task in this process when its result is asked for (jobs = 1)."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def submit(self, fn, *args):  # noqa: ANN001, ANN201
        return _Deferred(lambda: fn(*args))


class _Deferred:
    """A result computed when asked for (so an inline run reports each task as it ends)."""

    def __init__(self, fn) -> None:  # noqa: ANN001
        self._fn = fn

    def result(self):  # noqa: ANN201
        return self._fn()


def _executor(jobs: int, threads: int):  # noqa: ANN202
    if jobs <= 1:
        return _Inline()
    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=set_threads,
                               initargs=(threads,))


def _auto_method() -> str:
    from nbs_edge.fisher.hessian import gram_available

    return "gram" if gram_available() else "exact"


def summarise(runs: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """scene -> method -> {metric: mean over seeds, metric_std: population std, n}."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in runs:
        out.setdefault(r["scene"], {}).setdefault(r["method"], {})
    for scene, methods in out.items():
        for method in methods:
            rs = [r for r in runs if r["scene"] == scene and r["method"] == method]
            row: dict[str, float] = {"n": len(rs)}
            for k in METRICS:
                vals = np.array([r[k] for r in rs], dtype=float)
                finite = vals[np.isfinite(vals)]
                row[k] = float(finite.mean()) if finite.size else math.nan
                row[f"{k}_std"] = float(finite.std()) if finite.size else math.nan
            methods[method] = row
    return out


def paired_margin(runs: list[dict], scene: str, a: str, b: str) -> dict[str, float] | None:
    """Mean and std over seeds of PSNR(a) - PSNR(b) on the same seed, and the seed std of each method."""
    by = {(r["method"], r["seed"]): r["psnr"] for r in runs if r["scene"] == scene}
    seeds = sorted({s for (m, s) in by if m == a} & {s for (m, s) in by if m == b})
    if not seeds:
        return None
    d = np.array([by[(a, s)] - by[(b, s)] for s in seeds])
    sa = np.std([by[(a, s)] for s in seeds])
    sb = np.std([by[(b, s)] for s in seeds])
    return {"margin_db": float(d.mean()), "paired_std_db": float(d.std()), "wins": int((d > 0).sum()),
            "seeds": len(seeds), "seed_std_db": float(max(sa, sb)),
            "exceeds_seed_std": bool(d.mean() > max(sa, sb))}


def write_markdown(result: dict, path: Path) -> None:
    lines = [f"# Next-best-view selection (offline FisherRF), sim scenes {', '.join(result['scenes'])}", "",
             f"{result['initial_views']} initial views, {result['views_to_add']} views added (one every "
             f"{result['select_every']} steps, {result['candidates']} candidates each from a pool of "
             f"{result['pool_views']} captured views), {result['steps']} steps, {result['image']} px, "
             f"{result['heldout_views']} held-out views, seeds {result['seeds']}, Hessian {result['hessian']}; "
             f"{result['minutes']:.1f} min ({result.get('jobs', 1)} worker(s) x {result['threads']} torch thread(s)). "
             "Mean +- std (population) over seeds. "
             "Paper: Blender bunny, offline, select every 2000 of 15000 steps (PSNR).", ""]
    for scene, methods in result["scenes"].items():
        lines += [f"## {scene}", "", "| method | PSNR | SSIM | D-ABS (m) | D-ABS-O (m) | paper PSNR |",
                  "|---|---|---|---|---|---|"]
        for m in METHODS:
            if m not in methods:
                continue
            r = methods[m]
            p = PAPER_PSNR[m]
            lines.append(f"| {m} | {r['psnr']:.2f} +- {r['psnr_std']:.2f} | {r['ssim']:.3f} +- {r['ssim_std']:.3f} | "
                         f"{r['d_abs']:.4f} +- {r['d_abs_std']:.4f} | {r['d_abs_o']:.4f} +- {r['d_abs_o_std']:.4f} | "
                         f"{'-' if p is None else f'{p:.2f}'} |")
        mg = result["margins"].get(scene)
        if mg:
            lines += ["", f"fisher-depth - random: {mg['margin_db']:+.2f} dB (paired std {mg['paired_std_db']:.2f}, "
                      f"{mg['wins']}/{mg['seeds']} seeds won; largest seed std {mg['seed_std_db']:.2f} dB: "
                      f"{'exceeds' if mg['exceeds_seed_std'] else 'does not exceed'} it). Paper: +0.96 dB."]
        lines.append("")
    path.write_text("\n".join(lines) + "\n")


def write_plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(result["scenes"])
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 4.2), squeeze=False)
    for ax, scene in zip(axes[0], scenes, strict=True):
        methods = [m for m in METHODS if m in result["scenes"][scene]]
        rows = [result["scenes"][scene][m] for m in methods]
        x = np.arange(len(methods))
        ax.bar(x - 0.2, [r["psnr"] for r in rows], 0.4, yerr=[r["psnr_std"] for r in rows], capsize=3,
               label=f"nbs-edge, sim {scene}")
        ax.bar(x + 0.2, [PAPER_PSNR[m] or 0 for m in methods], 0.4, alpha=0.6, label="paper, Blender bunny")
        lo = min([r["psnr"] - r["psnr_std"] for r in rows] + [v for v in PAPER_PSNR.values() if v]) - 1.0
        hi = max([r["psnr"] + r["psnr_std"] for r in rows] + [v for v in PAPER_PSNR.values() if v]) + 0.5
        ax.set_ylim(max(0.0, lo), hi)
        ax.set_xticks(x, methods, rotation=20, ha="right")
        ax.set_ylabel("held-out PSNR (dB)")
        ax.set_title(f"{scene}: {len(result['seeds'])} seeds, mean +- std")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def result_document(runs: list[dict], sizes: Sizes, seeds: list[int], meta: dict) -> dict:
    scenes = summarise(runs)
    margins = {s: paired_margin(runs, s, "fisher-depth", "random") for s in scenes}
    return {"scenes": scenes, "seeds": seeds, "steps": sizes.steps, "initial_views": sizes.initial_views,
            "views_to_add": sizes.views_to_add, "select_every": sizes.select_every, "candidates": sizes.candidates,
            "pool_views": sizes.capture_views - sizes.initial_views, "heldout_views": sizes.eval_views,
            "image": f"{sizes.width}x{sizes.height}", "offline": {"camera_opt": False, "pose_noise": False},
            "margins": {s: m for s, m in margins.items() if m is not None}, "paper_psnr": PAPER_PSNR,
            **meta, "runs": runs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny images and schedule, 1 seed (same code path)")
    ap.add_argument("--scenes", nargs="+", default=SCENES, choices=SCENES)
    ap.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=None, help="total steps (select_every scales along)")
    ap.add_argument("--views-to-add", type=int, default=None,
                    help="views added (select_every becomes steps // (views + 1))")
    ap.add_argument("--hessian", default="auto", choices=["auto", "exact", "gram", "hutchinson"])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=2,
                    help="worker processes (1 torch thread each when > 1; faster than 2 threads on a busy 2-core box)")
    ap.add_argument("--name", default=None, help="results file stem (default nbv / nbv_quick)")
    args = ap.parse_args()
    threads = set_threads(args.threads or (1 if args.jobs > 1 else None))
    sizes = QUICK if args.quick else FULL
    if args.steps:
        every = max(1, args.steps * sizes.select_every // sizes.steps)
        sizes = Sizes(**{**sizes.__dict__, "steps": args.steps, "select_every": every})
    if args.views_to_add:
        sizes = Sizes(**{**sizes.__dict__, "views_to_add": args.views_to_add,
                         "select_every": sizes.steps // (args.views_to_add + 1)})
    seeds = args.seeds if args.seeds is not None else ([0] if args.quick else [0, 1, 2])
    name = args.name or ("nbv_quick" if args.quick else "nbv")
    console = Console()
    t_start = time.perf_counter()
    runs: list[dict] = []
    hessian = _auto_method() if args.hessian == "auto" else args.hessian
    meta = {"threads": threads, "jobs": args.jobs, "hessian": hessian}
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    tasks = [(scene, seed, m) for scene in args.scenes for seed in seeds for m in args.methods]
    with Progress(console=console) as bar, _executor(args.jobs, threads) as pool:
        task = bar.add_task("nbv", total=len(tasks))
        futures = [pool.submit(run_task, scene, seed, m, sizes, args.hessian) for scene, seed, m in tasks]
        for fut in futures:  # in submission order: bunny first, so a cut-short run still answers bunny
            r = fut.result()
            runs.append(r)
            bar.console.print(f"{r['scene']} seed {r['seed']} {r['method']:16s} PSNR {r['psnr']:.2f} SSIM {r['ssim']:.3f} "
                              f"D-ABS {r['d_abs']:.4f} picks {r['picks']} ({r['seconds']:.0f} s, "
                              f"selection {sum(r['selection_s']):.1f} s)")
            bar.advance(task)
            partial = result_document(runs, sizes, seeds, {**meta, "minutes": (time.perf_counter() - t_start) / 60,
                                                           "complete": False})
            (RESULTS_DIR / f"{name}.json").write_text(json.dumps(partial, indent=2) + "\n")
    doc = result_document(runs, sizes, seeds, {**meta, "minutes": (time.perf_counter() - t_start) / 60,
                                               "complete": True})
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(doc, indent=2) + "\n")
    write_markdown(doc, RESULTS_DIR / f"{name}.md")
    write_plot(doc, RESULTS_DIR / f"{name}.png")
    for scene, mg in doc["margins"].items():
        console.print(f"{scene}: fisher-depth - random = [bold]{mg['margin_db']:+.2f} dB[/] "
                      f"({mg['wins']}/{mg['seeds']} seeds; seed std {mg['seed_std_db']:.2f} dB; "
                      f"{'exceeds' if mg['exceeds_seed_std'] else 'within'} seed std); paper +0.96 dB")
    console.print(f"{doc['minutes']:.1f} min; wrote {RESULTS_DIR / name}.{{json,md,png}}")


if __name__ == "__main__":
    main()
