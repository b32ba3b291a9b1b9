"""Issue 19: which depth supervision gets the object's shape right, not only its colours.

    python -m bench.depthloss [--split dev] [--seeds 100 101 102] [--scenes ...] [--candidates ...]
                              [--quick] [--steps S] [--heldout N] [--jobs 2 | --ray ADDRESS] [--resume]
    python -m bench.depthloss --split test [--jobs 2] [--resume]   (the chosen default against pearson+none)
    python -m bench.depthloss --report bench/results/depthloss.json  (re-render the markdown, marking a stale file)

Sizes: the full sizes (700 steps, 34 held-out views) for both splits; ``--quick`` is a smoke run only.

Protocol (issue 15): candidates are compared and the default chosen on development seeds (100+); the test seeds
(0-7) run once, for the chosen default and the Pearson-only default, and are never chosen on. Per scene
(``bunny``, ``table``, ``mirror-like``) and seed: the 6-view few-shot capture of bench.fewshot (sims v2: stereo
depth noise, mono warps, mask tracking failures; the arm's pose noise), trained as the runtime trains
(bench/depthloss_setup.py) with each candidate depth loss and regulariser; 34 held-out exact renders at true
poses. Figures: PSNR, SSIM, D-ABS, D-ABS-O, and the surface error (splat.metrics.surface_error: the object's
true surface samples against the Gaussian centres of opacity > 0.5, both directions, averaged), as mean and
95 % t-interval over seeds; paired differences against ``pearson+none`` per scene.

Choice (stated before the dev sweep ran): over the non-specular scenes (bunny, table; a specular scene is
the documented case for switching to Pearson), the candidate with the lowest mean D-ABS-O among those whose
mean PSNR is within 0.3 dB of the best candidate's. ``--split dev`` writes bench/results/depthloss_dev.{json,md,png}
(rows, choice, default); ``--split test`` reads that file's default and writes bench/results/depthloss.{json,md,png}
(the dev rows and choice, then the test rows and the must-reach verdicts). ``--quick``: depthloss_quick*. Each
split carries its commit, config and command.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, provenance, stale_banner  # noqa: E402
from bench.depthloss_setup import (  # noqa: E402
    BASELINE,
    CANDIDATES,
    SCENES,
    confidence_stats,
    initial_model,
    splat_config,
    split,
    train_config,
    training_views,
)
from bench.fewshot_setup import camera, capture, heldout_views  # noqa: E402
from bench.nbv import DEFAULT_SEEDS, check_seeds  # noqa: E402
from bench.nbv_stats import paired_ci  # noqa: E402
from bench.sweep import SweepError, Task, make_executor, run_sweep  # noqa: E402
from nbs_edge.errors import ConfigError  # noqa: E402
from nbs_edge.sims.renderer import Renderer  # noqa: E402
from nbs_edge.sims.scenes import build_scene  # noqa: E402
from nbs_edge.sims.truth import object_surface  # noqa: E402
from nbs_edge.splat.metrics import evaluate, surface_error  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402

METRICS = ("psnr", "ssim", "d_abs", "d_abs_o", "surface_error_m", "surface_to_model_m", "model_to_surface_m")
CHOICE_SCENES = ("bunny", "table")
PSNR_TOLERANCE_DB = 0.3
HALF = 0.5  # must reach: the default's D-ABS-O at most half of Pearson-only's on the test seeds


_CAPTURES: dict[tuple, tuple] = {}


def run_task(seed: int, scene: str, candidate: str, steps: int, quick: bool, heldout: int, sims: str = "v2") -> dict:
    """One (scene, seed, candidate) run for bench.sweep; the capture is built once per worker, scene and seed."""
    key = (seed, scene, quick, heldout, sims)
    if key not in _CAPTURES:
        _CAPTURES.clear()
        world = build_scene(scene, 0)
        renderer = Renderer(world)
        cap = capture(seed, quick, renderer, sims, pose_noise=True, scene_name=scene)
        held, held_depths = heldout_views(cap, heldout, quick, renderer)
        _CAPTURES[key] = (cap, held, held_depths, object_surface(world), world.table_height)
    cap, held, held_depths, surface, table_z = _CAPTURES[key]
    torch.manual_seed(seed)
    splat = splat_config(steps, torch.get_num_threads())
    trainer = Trainer(initial_model(cap, seed, splat.sh_degree), training_views(cap), train_config(candidate, steps),
                      splat, seed=seed)
    t0 = time.perf_counter()
    decayed = sum(r.floaters for r in trainer.train(steps))
    train_s = time.perf_counter() - t0
    model = trainer.snapshot()
    m = evaluate(model, held, held_depths)
    se = surface_error(model.means, model.opacities, surface, ground_z=table_z)
    loss, reg = split(candidate)
    return {"candidate": candidate, "loss": loss, "regulariser": reg, "scene": scene, "seed": seed,
            "psnr": m["psnr"], "ssim": m["ssim"], "d_abs": m["d_abs"], "d_abs_o": m["d_abs_o"],
            "surface_error_m": se.symmetric_m, "surface_to_model_m": se.to_model_m,
            "model_to_surface_m": se.to_surface_m, "surface_gaussians": se.gaussians,
            "gaussians_final": model.num_gaussians, "floater_decays": decayed, "train_s": train_s,
            "confidence": confidence_stats(cap)}


# --------------------------------------------------------------------------- statistics


def _mean_ci(values: list[float]) -> tuple[float, list[float] | None]:
    v = np.array([x for x in values if x is not None and not math.isnan(x)], dtype=float)
    if not len(v):
        return math.nan, None
    ci = paired_ci(v)
    return float(v.mean()), list(ci) if ci else None


def summarise(runs: list[dict], split_name: str) -> list[dict]:
    """One row per (candidate, scene): mean and 95 % t-interval over seeds of every metric."""
    rows = []
    for cand in CANDIDATES:
        for scene in SCENES:
            rs = [r for r in runs if r["candidate"] == cand and r["scene"] == scene]
            if not rs:
                continue
            loss, reg = split(cand)
            row: dict = {"loss": loss, "regulariser": reg, "scene": scene, "candidate": cand, "split": split_name,
                         "n": len(rs), "seeds": sorted(r["seed"] for r in rs)}
            for k in METRICS:
                row[k], row[f"{k}_ci95"] = _mean_ci([r[k] for r in rs])
            row["train_s"] = float(np.mean([r["train_s"] for r in rs]))
            rows.append(row)
    return rows


def paired_diff(runs: list[dict], scene: str, a: str, b: str, metric: str) -> dict | None:
    """metric(a) - metric(b) on the seeds both ran: mean, paired-t 95 % CI, ratio of the means, n."""
    by = {(r["candidate"], r["seed"]): r[metric] for r in runs if r["scene"] == scene}
    seeds = sorted({s for (c, s) in by if c == a} & {s for (c, s) in by if c == b})
    if not seeds:
        return None
    d = np.array([by[(a, s)] - by[(b, s)] for s in seeds], dtype=float)
    ci = paired_ci(d)
    mean_b = float(np.mean([by[(b, s)] for s in seeds]))
    return {"mean": float(d.mean()), "ci95": list(ci) if ci else None, "n": len(seeds),
            "ratio": float(np.mean([by[(a, s)] for s in seeds]) / mean_b) if mean_b else None,
            "excludes_zero": bool(ci and (ci[0] > 0 or ci[1] < 0))}


def choose_default(runs: list[dict]) -> dict:
    """The issue's rule on the non-specular scenes: lowest D-ABS-O within 0.3 dB PSNR of the best PSNR."""
    per: dict[str, dict] = {}
    for cand in CANDIDATES:
        rs = [r for r in runs if r["candidate"] == cand and r["scene"] in CHOICE_SCENES]
        if rs:
            per[cand] = {"psnr": float(np.mean([r["psnr"] for r in rs])),
                         "d_abs_o": float(np.mean([r["d_abs_o"] for r in rs])), "n": len(rs)}
    if not per:
        raise SweepError("depthloss: no runs on the choice scenes to choose from")
    best_psnr = max(p["psnr"] for p in per.values())
    eligible = [c for c, p in per.items() if p["psnr"] >= best_psnr - PSNR_TOLERANCE_DB]
    default = min(eligible, key=lambda c: per[c]["d_abs_o"])
    return {"default": default, "rule": f"lowest mean D-ABS-O over {list(CHOICE_SCENES)} among candidates within "
            f"{PSNR_TOLERANCE_DB} dB of the best mean PSNR", "best_psnr_candidate": max(per, key=lambda c: per[c]["psnr"]),
            "best_psnr": best_psnr, "eligible": eligible, "per_candidate": per}


def paired_section(runs: list[dict], candidates: list[str]) -> dict:
    out: dict = {}
    for scene in SCENES:
        for cand in candidates:
            if cand == BASELINE:
                continue
            entry = {m: paired_diff(runs, scene, cand, BASELINE, m) for m in ("d_abs_o", "psnr", "surface_error_m")}
            if entry["d_abs_o"] is not None:
                out[f"{scene}/{cand}-vs-{BASELINE}"] = entry
    return out


def must_reach(runs: list[dict], default: str) -> dict:
    """Test seeds: D-ABS-O(default) <= half of Pearson-only's on bunny and table, the paired CI excluding zero."""
    out = {}
    for scene in SCENES:
        p = paired_diff(runs, scene, default, BASELINE, "d_abs_o")
        if p is None:
            continue
        ok = p["ratio"] is not None and p["ratio"] <= HALF and bool(p["ci95"] and p["ci95"][1] < 0)
        out[scene] = {**p, "reached": ok if scene in CHOICE_SCENES else None}
    return out


# --------------------------------------------------------------------------- report


def _ci(ci: list[float] | None, scale: float = 1.0, d: int = 1) -> str:
    return "n/a" if ci is None else f"[{ci[0] * scale:.{d}f}, {ci[1] * scale:.{d}f}]"


def write_markdown(doc: dict, path: Path) -> None:
    lines = ["# Depth supervision (issue 19)", "", *stale_banner(doc)]
    for name in ("dev", "test"):
        sec = doc.get(name)
        if not sec:
            continue
        lines += [f"## {name} seeds {sec['seeds']}", "",
                  f"{sec['steps']} steps, {sec['heldout']} held-out views, {sec['image']} px, sims {sec['sims']}, "
                  f"pose noise on; commit {str(sec.get('commit'))[:10]}{' (dirty)' if sec.get('dirty') else ''}; "
                  f"{sec['minutes']:.1f} min ({sec.get('machine', '')}); {sec.get('tasks', '?')} tasks of "
                  f"{sec.get('task_minutes', math.nan):.1f} min in all, {sec.get('resumed', 0)} of them resumed from "
                  "earlier records of the same task. Mean and 95 % t-interval over seeds; "
                  "D-ABS, D-ABS-O and the surface error in mm.", "",
                  "| scene | loss | regulariser | PSNR | SSIM | D-ABS | D-ABS-O | D-ABS-O CI | surface error | surf. CI |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in [r for r in doc["rows"] if r["split"] == name]:
            lines.append(f"| {r['scene']} | {r['loss']} | {r['regulariser']} | {r['psnr']:.2f} {_ci(r['psnr_ci95'], d=2)} "
                         f"| {r['ssim']:.3f} | {1e3 * r['d_abs']:.1f} | {1e3 * r['d_abs_o']:.1f} "
                         f"| {_ci(r['d_abs_o_ci95'], 1e3)} | {1e3 * r['surface_error_m']:.1f} "
                         f"| {_ci(r['surface_error_m_ci95'], 1e3)} |")
        lines += ["", f"Paired against `{BASELINE}` (candidate - baseline; D-ABS-O in mm, PSNR in dB):", ""]
        for k, e in sec["paired"].items():
            d, p = e["d_abs_o"], e["psnr"]
            lines.append(f"- {k}: D-ABS-O {1e3 * d['mean']:+.1f} mm {_ci(d['ci95'], 1e3)} (ratio "
                         f"{d['ratio']:.2f}), PSNR {p['mean']:+.2f} dB {_ci(p['ci95'], d=2)}, n {d['n']}")
        lines.append("")
    ch = doc.get("choice")
    if ch:
        lines += [f"**Default: `{doc['default']}`** ({ch['rule']}; best PSNR `{ch['best_psnr_candidate']}` "
                  f"{ch['best_psnr']:.2f} dB; eligible {', '.join(f'`{c}`' for c in ch['eligible'])}).", ""]
        lines += ["| candidate | mean PSNR (bunny, table) | mean D-ABS-O (mm) |", "|---|---|---|"]
        for c, p in sorted(ch["per_candidate"].items(), key=lambda kv: kv[1]["d_abs_o"]):
            lines.append(f"| {c} | {p['psnr']:.2f} | {1e3 * p['d_abs_o']:.1f} |")
        lines.append("")
    mr = (doc.get("test") or {}).get("must_reach")
    if mr:
        lines += ["Must reach (test seeds): D-ABS-O of the default at most half of Pearson-only's, CI excluding 0:", ""]
        for scene, e in mr.items():
            verdict = {True: "reached", False: "NOT reached", None: "reported"}[e["reached"]]
            lines.append(f"- {scene}: ratio {e['ratio']:.2f}, difference {1e3 * e['mean']:+.1f} mm "
                         f"{_ci(e['ci95'], 1e3)}: {verdict}")
        lines.append("")
    for name in ("dev", "test"):
        if doc.get(name):
            lines.append(f"Command ({name}): `{doc[name]['command']}`")
    path.write_text("\n".join(lines) + "\n")


def write_plot(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [s for s in ("dev", "test") if doc.get(s)]
    fig, axes = plt.subplots(len(splits), 3, figsize=(16, 4.2 * len(splits)), squeeze=False)
    for i, name in enumerate(splits):
        rows = [r for r in doc["rows"] if r["split"] == name]
        cands = [c for c in CANDIDATES if any(r["candidate"] == c for r in rows)]
        x = np.arange(len(cands))
        for j, (key, title, scale) in enumerate((("d_abs_o", "D-ABS-O (mm)", 1e3), ("surface_error_m",
                                                 "surface error (mm)", 1e3), ("psnr", "PSNR (dB)", 1.0))):
            ax = axes[i, j]
            for k, scene in enumerate(SCENES):
                by = {r["candidate"]: r for r in rows if r["scene"] == scene}
                vals = [by[c][key] * scale if c in by else np.nan for c in cands]
                err = [[(by[c][key] - by[c][f"{key}_ci95"][0]) * scale if c in by and by[c][f"{key}_ci95"] else 0
                        for c in cands], [(by[c][f"{key}_ci95"][1] - by[c][key]) * scale
                                          if c in by and by[c][f"{key}_ci95"] else 0 for c in cands]]
                ax.bar(x + (k - 1) * 0.27, vals, 0.27, yerr=err, label=scene, capsize=2)
            ax.set_xticks(x, cands, rotation=30, ha="right", fontsize=8)
            ax.set_title(f"{title}, {name} seeds")
            if j == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- entry point


def _section(args, seeds: list[int], steps: int, n_held: int, minutes: float, prov: dict, load0: float,
             candidates: list[str], records: list[dict], resumed: int) -> dict:
    cam = camera(args.quick)
    runs = [r["result"] for r in records]
    return {"seeds": seeds, "steps": steps, "heldout": n_held, "image": f"{cam.width}x{cam.height}", "sims": args.sims,
            "minutes": minutes, "task_minutes": sum(r["seconds"] for r in records) / 60, "tasks": len(records),
            "resumed": resumed, "machine": f"{os.cpu_count()} cores shared, 1-min load {load0:.1f} at the start and "
            f"{os.getloadavg()[0]:.1f} at the end", "paired": paired_section(runs, candidates), **prov}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=["dev", "test"], default="dev")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--scenes", nargs="+", default=SCENES, choices=SCENES)
    ap.add_argument("--candidates", nargs="+", default=None, choices=CANDIDATES,
                    help="dev: default all; test: the dev file's default and pearson+none")
    ap.add_argument("--quick", action="store_true", help="smaller images, few steps, 1 seed, 8 held-out views")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--heldout", type=int, default=None)
    ap.add_argument("--sims", default="v2", choices=["v1", "v2"])
    ap.add_argument("--threads", type=int, default=1, help="torch threads per run")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ray", default=None, metavar="ADDRESS")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--report", default=None, metavar="JSON", help="re-render the markdown of a results file")
    args = ap.parse_args(argv)
    console = Console()
    if args.report:
        doc = json.loads(Path(args.report).read_text())
        write_markdown(doc, Path(args.report).with_suffix(".md"))
        return
    name = "depthloss_quick" if args.quick else "depthloss"
    dev_json = RESULTS_DIR / f"{name}_dev.json"
    out_json = dev_json if args.split == "dev" else RESULTS_DIR / f"{name}.json"
    try:
        seeds = args.seeds or DEFAULT_SEEDS[args.split][:1 if args.quick else None]
        check_seeds(args.split, seeds)
        doc: dict = {}
        if args.split == "test":
            doc = json.loads(dev_json.read_text()) if dev_json.is_file() else {}
            if "choice" not in doc:
                raise ConfigError(f"depthloss: --split test runs the default chosen on the dev seeds; {dev_json} has "
                                  "none yet (run --split dev first)")
            candidates = args.candidates or list(dict.fromkeys([doc["default"], BASELINE]))
        else:
            candidates = args.candidates or CANDIDATES
        executor = make_executor(args.ray, args.jobs)
    except (ConfigError, SweepError) as exc:
        console.print(f"[red]{exc}[/red]")
        raise SystemExit(2) from None
    steps = args.steps or (150 if args.quick else 700)
    n_held = args.heldout or (8 if args.quick else 34)
    tasks = [Task(f"{scene}/s{seed}/{c}", "bench.depthloss:run_task",
                  {"seed": seed, "scene": scene, "candidate": c, "steps": steps, "quick": args.quick,
                   "heldout": n_held, "sims": args.sims}, args.threads)
             for scene in args.scenes for seed in seeds for c in candidates]
    # provenance of the code the runs start with (the commit and local changes of that moment)
    prov = provenance(["bench.depthloss", *(sys.argv[1:] if argv is None else argv)],
                      {"steps": steps, "candidates": candidates, "scenes": args.scenes,
                       "train": {c: train_config(c, steps).model_dump(mode="json") for c in candidates}})
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    resumed_keys: list[str] = []
    with Progress(console=console, transient=False) as bar:
        task_bar = bar.add_task(f"depth supervision ({args.split})", total=len(tasks))

        def show(rec: dict, resumed: bool) -> None:
            r = rec["result"]
            bar.console.print(f"{rec['key']:36s} PSNR {r['psnr']:.2f}  D-ABS {1e3 * r['d_abs']:.1f} mm  D-ABS-O "
                              f"{1e3 * r['d_abs_o']:.1f} mm  surface {1e3 * r['surface_error_m']:.1f} mm  "
                              f"{rec['seconds']:.0f} s{' (resumed)' if resumed else ''}")
            bar.advance(task_bar)
            if resumed:
                resumed_keys.append(rec["key"])

        records = run_sweep(tasks, Path("runs/sweeps") / f"{name}_{args.split}", executor, args.resume, show)
    runs = [r["result"] for r in records]
    section = _section(args, seeds, steps, n_held, (time.perf_counter() - t0) / 60, prov, load0, candidates, records,
                       len(resumed_keys))
    # dev: a fresh depthloss_dev file with the choice; test: depthloss.json, the dev file's rows and choice
    # followed by the test rows, so one table holds both splits
    doc["rows"] = [r for r in doc.get("rows", []) if r["split"] == "dev" and args.split == "test"] + summarise(
        runs, args.split)
    doc[args.split] = section
    doc.setdefault("runs", {})[args.split] = runs
    if args.split == "dev":
        doc["choice"] = choose_default(runs)
        doc["default"] = doc["choice"]["default"]
    else:
        section["must_reach"] = must_reach(runs, doc["default"])
    doc["seeds"] = sorted({s for sec in ("dev", "test") if doc.get(sec) for s in doc[sec]["seeds"]})
    doc.update({k: section[k] for k in ("commit", "dirty", "command")})
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(doc, indent=1) + "\n")
    write_markdown(doc, out_json.with_suffix(".md"))
    write_plot(doc, out_json.with_suffix(".png"))
    console.print(f"default: [bold]{doc['default']}[/]; {section['minutes']:.1f} min; wrote {out_json.with_suffix('')}"
                  ".{json,md,png}")


if __name__ == "__main__":
    main()
