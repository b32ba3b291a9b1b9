"""The paper's few-shot ablation on the sim bunny scene: which depth prior makes 6 views enough.

    python -m bench.fewshot [--split dev|test] [--seeds ...] [--quick] [--steps S] [--heldout 34]
                            [--methods ...] [--sims v2|v1] [--jobs 2 | --ray ADDRESS] [--resume] [--name N]
    python -m bench.fewshot --report bench/results/fewshot.json   (re-render the table, marking a stale file)

Protocol as bench.nbv: dev seeds 100-199 (``--split dev``, default 100-102), test seeds 0-7 for the
committed table. Per seed: 6 training views on the upper hemisphere around the bunny (random azimuth
phase and elevations), captured by the sim sensors of ``--sims`` (v2: active stereo depth, mono depth with
in-segment warps and edge bleeding, mask tracking failures), with the arm's pose noise on in every row
(the trainer and the lifting see the reported poses). Held-out views (34, fixed, clean renders, true poses)
are never trained on. Rows (NBS_PIPELINE.md, the paper's Table):

- no-depth:                          random initialisation, RGB losses only (3DGS without depth)
- pearson:                           random init + Pearson against the globally aligned mono depth
- lift-sensor-mse:                   lifted sensor depth + depth MSE against the sensor depth
- lift-global-pearson:               lifted globally aligned depth + Pearson (global target)
- lift-mask-pearson:                 lifted per-mask aligned depth + Pearson against the globally aligned depth
                                     (the paper's target: the main Pearson row)
- lift-mask-pearson-masktarget:      the same with the per-mask aligned depth as the Pearson target
- lift-mask-mse:                     lifted per-mask aligned depth + depth MSE against it
- lift-mask-mse+normals:             + normal supervision (normals of the aligned depth, weight 0.1)
- lift-mask-mse+normals+camera-opt:  + per-view camera optimisation (pose error before/after reported)
- dense-depth:                       Dense-Depth (Chung et al. 2024): random init, mono depth fitted globally
                                     to 300 sparse sensor points per view (standing in for SfM), depth MSE
                                     + depth smoothness (TV)

Every row: 0.8 L1 + 0.2 (1 - SSIM), scale regulariser, densification, the same step count and the same
number of initial Gaussians (random rows: uniform in a box around the scene centre); mask terms off.
Metrics on the held-out views: PSNR, SSIM, D-ABS, D-ABS-O. Runs through bench.sweep; writes
bench/results/<name>.{json,md,png} with the commit, config and command line.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, notes_lines, provenance, stale_banner  # noqa: E402
from bench.fewshot_setup import (  # noqa: E402, F401  (SCENE, VIEWS, capture, depth_errors: used by the tests)
    METHODS,
    SCENE,
    VIEWS,
    Capture,
    camera,
    capture,
    depth_errors,
    heldout_views,
    init_gaussians,
    train_config,
    training_views,
)
from bench.nbv import DEFAULT_SEEDS, check_seeds  # noqa: E402
from bench.nbv_stats import paired  # noqa: E402
from bench.sweep import SweepError, Task, make_executor, run_sweep  # noqa: E402
from nbs_edge.config import SplatConfig  # noqa: E402
from nbs_edge.errors import ConfigError  # noqa: E402
from nbs_edge.sims.renderer import Renderer  # noqa: E402
from nbs_edge.sims.scenes import build_scene  # noqa: E402
from nbs_edge.splat.metrics import evaluate  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402

NOTES = "fewshot_notes.md"  # appended to every few-shot table written in bench/results/
PAPER = {  # Blender bunny, 6 views: PSNR / SSIM / LPIPS, D-ABS where given (NBS_PIPELINE.md)
    "no-depth": {"psnr": 15.66, "ssim": 0.49, "lpips": 0.53},
    "pearson": {"psnr": 18.32, "ssim": 0.54, "lpips": 0.45},
    "lift-sensor-mse": {"psnr": 19.82, "ssim": 0.58, "lpips": 0.36, "d_abs": 0.18},
    "lift-mask-pearson": {"psnr": 20.21, "ssim": 0.65, "lpips": 0.43},
    "lift-mask-mse": {"psnr": 20.33, "ssim": 0.67, "lpips": 0.41, "d_abs": 0.16},
    "dense-depth": {"psnr": 18.82, "ssim": 0.55, "lpips": 0.44},
}
PAIRS = [("lift-mask-pearson", "no-depth"), ("lift-mask-mse", "lift-sensor-mse"),
         ("lift-mask-pearson", "lift-mask-pearson-masktarget"), ("lift-mask-mse+normals", "lift-mask-mse"),
         ("lift-mask-mse+normals+camera-opt", "lift-mask-mse+normals"), ("lift-mask-mse", "dense-depth")]


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two T_world_camera."""
    dt = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])) * 1e3
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dt, float(np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0))))


def run_method(method: str, cap: Capture, steps: int, seed: int, held: list, held_depths: list,
               n_random: int, threads: int) -> dict:
    torch.manual_seed(seed)
    model = init_gaussians(method, cap, n_random, seed)
    n0 = model.num_gaussians
    splat = SplatConfig(sh_degree=1, sh_increase_every=max(1, steps // 2), torch_threads=threads)
    trainer = Trainer(model, training_views(method, cap, seed), train_config(method, steps), splat, seed=seed)
    t0 = time.perf_counter()
    trainer.train(steps)
    train_s = time.perf_counter() - t0
    metrics = evaluate(trainer.snapshot(), held, held_depths)
    before = [pose_error(v.T_world_camera, T) for v, T in zip(cap.views, cap.true_poses, strict=True)]
    after = [pose_error(trainer.refined_pose(i), T) for i, T in enumerate(cap.true_poses)]
    return {"method": method, "seed": seed, "psnr": metrics["psnr"], "ssim": metrics["ssim"],
            "d_abs": metrics["d_abs"], "d_abs_o": metrics["d_abs_o"], "gaussians_initial": n0,
            "gaussians_final": trainer.model.num_gaussians, "train_s": train_s,
            "pose_error_before": {"trans_mm": float(np.mean([b[0] for b in before])),
                                  "rot_deg": float(np.mean([b[1] for b in before]))},
            "pose_error_after": {"trans_mm": float(np.mean([a[0] for a in after])),
                                 "rot_deg": float(np.mean([a[1] for a in after]))}}


_CAPTURES: dict[tuple, tuple] = {}


def run_task(seed: int, method: str, steps: int, quick: bool, heldout: int, sims: str = "v2") -> dict:
    """One (seed, row) run for bench.sweep; the capture is built once per worker and seed."""
    key = (seed, quick, heldout, sims)
    if key not in _CAPTURES:
        _CAPTURES.clear()
        renderer = Renderer(build_scene(SCENE, 0))
        cap = capture(seed, quick, renderer, sims, pose_noise=True)
        held, held_depths = heldout_views(cap, heldout, quick, renderer)
        n_random = len(init_gaussians("lift-mask-pearson", cap, None, seed))
        _CAPTURES[key] = (cap, held, held_depths, n_random)
    cap, held, held_depths, n_random = _CAPTURES[key]
    out = run_method(method, cap, steps, seed, held, held_depths, n_random, torch.get_num_threads())
    out["prior_errors"] = depth_errors(cap)
    return out


def summarise(runs: list[dict]) -> list[dict]:
    rows = []
    for m in METHODS:
        rs = [r for r in runs if r["method"] == m]
        if not rs:
            continue
        row: dict = {"method": m, "n": len(rs)}
        for k in ("psnr", "ssim", "d_abs", "d_abs_o"):
            vals = np.array([r[k] for r in rs], dtype=float)
            row[k] = float(np.nanmean(vals))
            row[f"{k}_std"] = float(np.nanstd(vals))
        for when in ("before", "after"):
            row[f"pose_{when}"] = {u: float(np.mean([r[f"pose_error_{when}"][u] for r in rs]))
                                   for u in ("trans_mm", "rot_deg")}
        row["paper"] = PAPER.get(m, {})
        rows.append(row)
    return rows


def paired_rows(runs: list[dict]) -> dict:
    tagged = [{**r, "scene": SCENE} for r in runs]
    return {f"{a}-vs-{b}": p for a, b in PAIRS if (p := paired(tagged, SCENE, a, b)) is not None}


def _ci(ci: list[float] | None) -> str:
    return "n/a" if ci is None else f"[{ci[0]:+.2f}, {ci[1]:+.2f}]"


def write_markdown(doc: dict, path: Path) -> None:
    def fmt(v: float | None, d: int = 2) -> str:
        return "-" if v is None else f"{v:.{d}f}"

    lines = [f"# Few-shot ablation, sim `{doc['scene']}` scene, {doc['views']} views", "", *stale_banner(doc)]
    lines += [f"{doc['steps']} steps, seeds {doc['seeds']} ({doc.get('split')}), {doc['heldout']} held-out views, "
              f"{doc['image']} px, sims {doc.get('sims')}, pose noise on in every row; commit "
              f"{str(doc.get('commit'))[:10]}; {doc['minutes']:.1f} min. Mean +- std over seeds; paired-t 95 % CIs. "
              "Paper: Blender bunny, 6 views.", "",
              "| method | PSNR | SSIM | D-ABS (m) | D-ABS-O (m) | pose err after (mm / deg) | paper PSNR | paper SSIM |",
              "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        p = r["paper"]
        pa = r["pose_after"]
        lines.append(f"| {r['method']} | {r['psnr']:.2f} +- {r['psnr_std']:.2f} | {r['ssim']:.3f} +- {r['ssim_std']:.3f} "
                     f"| {r['d_abs']:.4f} +- {r['d_abs_std']:.4f} | {r['d_abs_o']:.4f} +- {r['d_abs_o_std']:.4f} "
                     f"| {pa['trans_mm']:.2f} / {pa['rot_deg']:.3f} | {fmt(p.get('psnr'))} | {fmt(p.get('ssim'))} |")
    if doc["rows"]:
        pb = doc["rows"][0]["pose_before"]
        lines += ["", f"Reported-pose error before optimisation: {pb['trans_mm']:.2f} mm / {pb['rot_deg']:.3f} deg "
                  "(mean over training views; rows without camera-opt keep it)."]
    lines += [""] + [f"- {k}: {p['mean_db']:+.2f} dB, 95 % CI {_ci(p['ci95'])}, {p['wins']}/{p['n']} seeds"
                     for k, p in doc["paired"].items()]
    lines += ["", f"Per-view depth error of the priors (mean |aligned - truth|, m), seed {doc['seeds'][0]}:", "",
              "| view | global | per-mask | object global | object per-mask | relabelled | sensor kept |",
              "|---|---|---|---|---|---|---|"]
    for e in doc["prior_errors"]:
        lines.append(f"| {e['view']} | {e['global']:.4f} | {e['per_mask']:.4f} | {e['object_global']:.4f} "
                     f"| {e['object_per_mask']:.4f} | {e['relabelled']} | {e['sensor_kept']} |")
    lines += ["", f"Command: `{doc.get('command')}`", ""]
    lines += notes_lines(path, NOTES)  # the hand-written reading of the table (rows, what it shows)
    path.write_text("\n".join(lines) + "\n")


def write_plot(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["method"] for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    ax.bar(x - 0.2, [r["psnr"] for r in rows], 0.4, yerr=[r["psnr_std"] for r in rows], label="nbs-edge (sim)")
    ax.bar(x + 0.2, [r["paper"].get("psnr") or 0 for r in rows], 0.4, label="paper (Blender)", alpha=0.6)
    ax.set_title("PSNR (dB), held-out views")
    ax.legend()
    axes[1].bar(x, [r["ssim"] for r in rows], yerr=[r["ssim_std"] for r in rows])
    axes[1].set_title("SSIM")
    axes[2].bar(x - 0.2, [r["d_abs"] for r in rows], 0.4, yerr=[r["d_abs_std"] for r in rows], label="D-ABS")
    axes[2].bar(x + 0.2, [r["d_abs_o"] for r in rows], 0.4, yerr=[r["d_abs_o_std"] for r in rows], label="D-ABS-O")
    axes[2].set_title("depth error (m)")
    axes[2].legend()
    for a in axes:
        a.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=["dev", "test"], default="dev")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--quick", action="store_true", help="smaller images, few steps, 1 seed, 8 held-out views")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--heldout", type=int, default=None)
    ap.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    ap.add_argument("--sims", default="v2", choices=["v1", "v2"])
    ap.add_argument("--threads", type=int, default=1, help="torch threads per run")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ray", default=None, metavar="ADDRESS")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--name", default=None, help="results file stem (default fewshot / fewshot_dev / *_quick)")
    ap.add_argument("--report", default=None, metavar="JSON", help="re-render the markdown of a results file")
    args = ap.parse_args(argv)
    console = Console()
    if args.report:
        doc = json.loads(Path(args.report).read_text())
        write_markdown(doc, Path(args.report).with_suffix(".md"))
        return
    try:
        seeds = args.seeds or DEFAULT_SEEDS[args.split][:1 if args.quick else None]
        check_seeds(args.split, seeds)
        executor = make_executor(args.ray, args.jobs)
    except (ConfigError, SweepError) as exc:
        console.print(f"[red]{exc}[/red]")
        raise SystemExit(2) from None
    steps = args.steps or (150 if args.quick else 700)
    n_held = args.heldout or (8 if args.quick else 34)
    name = args.name or ("fewshot" if args.split == "test" else "fewshot_dev") + ("_quick" if args.quick else "")
    tasks = [Task(f"s{seed}/{m}", "bench.fewshot:run_task", {"seed": seed, "method": m, "steps": steps,
                                                            "quick": args.quick, "heldout": n_held, "sims": args.sims},
                  args.threads) for seed in seeds for m in args.methods]
    t0 = time.perf_counter()
    with Progress(console=console, transient=False) as bar:
        task_bar = bar.add_task("few-shot ablation", total=len(tasks))

        def show(rec: dict, resumed: bool) -> None:
            r = rec["result"]
            bar.console.print(f"{rec['key']:40s} PSNR {r['psnr']:.2f}  SSIM {r['ssim']:.3f}  D-ABS {r['d_abs']:.4f}  "
                              f"D-ABS-O {r['d_abs_o']:.4f}{' (resumed)' if resumed else ''}")
            bar.advance(task_bar)

        records = run_sweep(tasks, Path("runs/sweeps") / name, executor, args.resume, show)
    runs = [r["result"] for r in records]
    cam = camera(args.quick)
    doc = {"scene": SCENE, "views": VIEWS, "steps": steps, "seeds": seeds, "heldout": n_held, "split": args.split,
           "sims": args.sims, "image": f"{cam.width}x{cam.height}", "minutes": (time.perf_counter() - t0) / 60,
           "threads": args.threads,
           **provenance(["bench.fewshot", *(sys.argv[1:] if argv is None else argv)],
                        {"steps": steps, "methods": args.methods, "train": {m: train_config(m, steps).model_dump(
                            mode="json") for m in args.methods}}),
           "prior_errors": runs[0]["prior_errors"] if runs else [], "rows": summarise(runs),
           "paired": paired_rows(runs), "runs": runs}
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
    write_markdown(doc, RESULTS_DIR / f"{name}.md")
    write_plot(doc["rows"], RESULTS_DIR / f"{name}.png")
    for k, p in doc["paired"].items():
        console.print(f"{k}: [bold]{p['mean_db']:+.2f} dB[/] CI {p['ci95']}")
    console.print(f"{doc['minutes']:.1f} min; wrote {RESULTS_DIR / name}.{{json,md,png}}")


if __name__ == "__main__":
    main()
