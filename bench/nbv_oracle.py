"""How much does one chosen view matter, and does a strategy's score rank the offer by it? (dev seeds only)

    python -m bench.nbv_oracle [--seeds 100 101 102] [--scenes bunny table procedural] [--jobs 2] [--resume]

For each (scene, seed) of bench.nbv's protocol, the first selection round's offer (10 pool views, after 120
steps) is scored by fisher-depth, fisher-rgb, fisher-combined and farthest; then each offered view in turn is
added alone and training runs to the end (600 steps, no further selection). Per (scene, seed):

- the spread of held-out PSNR over the 10 offered views (what one pick can change at most);
- oracle - mean: the best view against the expected outcome of a random pick;
- each strategy's pick - mean, its rank among the 10, and Kendall tau between its scores and the PSNRs.

Writes bench/results/nbv_oracle_dev.{json,md} with the commit, the config and the command line.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from bench.common import RESULTS_DIR, provenance, stale_banner  # noqa: E402
from bench.nbv import check_seeds  # noqa: E402
from bench.nbv_run import _nan_to_none, cached_trial  # noqa: E402
from bench.nbv_setup import Sizes  # noqa: E402
from bench.nbv_stats import kendall_tau  # noqa: E402
from bench.sweep import Task, make_executor, run_sweep  # noqa: E402

STRATEGIES = ("fisher-depth", "fisher-rgb", "fisher-combined", "farthest")


def run_forced(scene: str, seed: int, j: int, sizes: dict) -> dict:
    """Add offer[j] of round 0 alone and train to the end; with j == 0 also every strategy's scores of the offer."""
    from bench.nbv_run import METRICS
    from nbs_edge.fisher.view_selector import ViewSelector
    from nbs_edge.splat.metrics import evaluate
    from nbs_edge.splat.trainer import Trainer

    sz = Sizes(**sizes)
    trial = cached_trial(scene, seed, sz)
    cfg = trial.cfg.model_copy(deep=True)
    trainer = Trainer(trial.initial_model(), list(trial.initial), cfg.train, cfg.splat, seed=seed)
    trainer.train(sz.select_every)
    offer = trial.candidates(0, set())
    strategies = {}
    if j == 0:
        snap = trainer.snapshot()
        cams = [trial.pool[i].raster_camera for i in offer]
        for method in STRATEGIES:
            fc = cfg.fisher.model_copy(update={"strategy": method})
            sel = ViewSelector(fc, seed=seed).select(snap, list(trainer.views), cams, trainer.active_sh_degree())
            strategies[method] = {"scores": _nan_to_none(sel.scores), "best": sel.best}
    trainer.add_view(trial.pool[offer[j]])
    trainer.train(sz.steps - trainer.step_count)
    m = evaluate(trainer.snapshot(), trial.heldout, None, None, trainer.backend)
    return {"scene": scene, "seed": seed, "j": j, "offer": offer, **{k: float(m[k]) for k in METRICS},
            "strategies": strategies}


def summarise(runs: list[dict], n_offer: int) -> list[dict]:
    """One row per complete (scene, seed): spread, oracle - mean, and per strategy pick - mean, rank, tau."""
    by: dict[tuple[str, int], dict[int, dict]] = {}
    for r in runs:
        by.setdefault((r["scene"], r["seed"]), {})[r["j"]] = r
    rows = []
    for (scene, seed), js in sorted(by.items()):
        if len(js) < n_offer or not js[0]["strategies"]:
            continue
        psnr = [js[j]["psnr"] for j in range(n_offer)]
        mean = statistics.fmean(psnr)
        row: dict = {"scene": scene, "seed": seed, "spread_db": max(psnr) - min(psnr), "oracle_db": max(psnr) - mean}
        for m, s in js[0]["strategies"].items():
            pick = s["best"]
            row[m] = {"pick_db": psnr[pick] - mean, "rank": 1 + sum(p > psnr[pick] for p in psnr),
                      "tau": None if m == "farthest" else kendall_tau(s["scores"], psnr)}
        rows.append(row)
    return rows


def write_markdown(doc: dict, path: Path) -> None:
    rows = doc["rows"]
    lines = ["# One pick's headroom and whether the strategies rank it (development seeds)", "", *stale_banner(doc),
             f"First selection round of bench.nbv's protocol ({doc['width']}x{doc['height']} px, "
             f"{doc['steps']} steps, {doc['heldout']} held-out views), seeds {doc['seeds']}: each of the "
             f"{doc['candidates']} offered views added alone, training to the end; commit "
             f"{str(doc.get('commit'))[:10]}. 'pick - mean': the strategy's pick against the mean over the offer "
             "(a random pick's expectation); rank 1 = best of the offer; tau: Kendall between scores and PSNR.", "",
             "| scene | seed | spread (dB) | oracle - mean | " + " | ".join(
                 f"{m} pick - mean / rank / tau" for m in STRATEGIES) + " |",
             "|---|---|---|---|" + "---|" * len(STRATEGIES)]

    def cell(s: dict) -> str:
        tau = "-" if s['tau'] is None else f"{s['tau']:+.2f}"
        return f"{s['pick_db']:+.2f} / {s['rank']} / {tau}"

    for r in rows:
        lines.append(f"| {r['scene']} | {r['seed']} | {r['spread_db']:.2f} | {r['oracle_db']:+.2f} | "
                     + " | ".join(cell(r[m]) for m in STRATEGIES) + " |")
    if rows:
        def mean(f, spec: str = "+.2f") -> str:  # noqa: ANN001
            vals = [v for r in rows if (v := f(r)) is not None]
            return format(statistics.fmean(vals), spec) if vals else "-"
        lines.append(f"| **mean** | {len(rows)} | {mean(lambda r: r['spread_db'], '.2f')} | {mean(lambda r: r['oracle_db'])} | "
                     + " | ".join(f"{mean(lambda r, m=m: r[m]['pick_db'])} / {mean(lambda r, m=m: r[m]['rank'], '.1f')} / "
                                  f"{mean(lambda r, m=m: r[m]['tau'])}" for m in STRATEGIES) + " |")
    lines += ["", f"Command: `{doc.get('command')}`", ""]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[100, 101, 102])
    ap.add_argument("--scenes", nargs="+", default=["bunny", "table", "procedural"],
                    choices=["bunny", "table", "procedural"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ray", default=None, metavar="ADDRESS")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--report", metavar="JSON", help="re-render the markdown of a results file")
    args = ap.parse_args(argv)
    if args.report:
        write_markdown(json.loads(Path(args.report).read_text()), Path(args.report).with_suffix(".md"))
        return
    check_seeds("dev", args.seeds)  # a study that looks at outcomes: never on the test seeds
    sizes = Sizes()
    sz = asdict(sizes)
    tasks = [Task(f"{sc}/s{s}/j{j}", "bench.nbv_oracle:run_forced", {"scene": sc, "seed": s, "j": j, "sizes": sz}, 1)
             for sc in args.scenes for s in args.seeds for j in range(sizes.candidates)]
    meta = provenance(["bench.nbv_oracle", *(sys.argv[1:] if argv is None else argv)],
                      {"sizes": sz, "scenes": args.scenes, "strategies": list(STRATEGIES)})
    console = Console()
    executor = make_executor(args.ray, args.jobs)
    with Progress(console=console) as bar:
        task_bar = bar.add_task("nbv_oracle", total=len(tasks))
        records = run_sweep(tasks, Path("runs/sweeps/nbv_oracle"), executor, args.resume,
                            lambda rec, resumed: bar.advance(task_bar))
    runs = [r["result"] for r in records]
    doc = {"rows": summarise(runs, sizes.candidates), "seeds": args.seeds, "width": sizes.width,
           "height": sizes.height, "steps": sizes.steps, "heldout": sizes.eval_views, "candidates": sizes.candidates,
           **meta, "runs": runs}
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    out = RESULTS_DIR / "nbv_oracle_dev.json"
    out.write_text(json.dumps(doc, indent=1) + "\n")
    write_markdown(doc, out.with_suffix(".md"))
    console.print(f"wrote {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
