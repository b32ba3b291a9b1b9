"""`make demo` repeated: held-out PSNR, SSIM and the geometry figures of the default run, with its spread.

    python -m bench.demo [--runs 3] [--config examples/demo.toml] [--name demo]

Runs ``nbs-edge run --mock --config CONFIG`` RUNS times one after another (each in its own interpreter, into
runs/bench-NAME/<commit>-<i>), reads each run's metrics.json and writes bench/results/NAME.{json,md}: per run
PSNR, SSIM, D-ABS-O, D-ABS, surface error, wall time and the 1-minute load at its start; the mean, standard
deviation and 95 % t-interval of the mean PSNR, set against the reference figure of issue 19 (26.4 dB: the
mean is "lower beyond noise" only when the whole interval lies below it). The run is not seeded per repeat:
the supervisor's selections race training on the wall clock, so the spread between repeats is real.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console

from bench.common import REPO, RESULTS_DIR, provenance
from bench.nbv_stats import paired_ci

REFERENCE_PSNR = 26.4  # issue 19: `make demo` before the depth supervision changed
FIELDS = (("psnr", "psnr"), ("ssim", "ssim"), ("d_abs_o_m", "d_abs_o"), ("d_abs_m", "d_abs"),
          ("surface_error_m", "surface_error_m"), ("depth_mode", "depth_mode"), ("strategy", "strategy"))


def run_once(config: str, out: Path) -> dict:
    """One `nbs-edge run --mock` into ``out``; its metrics with wall time and load."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "nbs_edge", "run", "--mock", "--config", config, "--out", str(out)]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"bench.demo: {' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    return {**{key: metrics.get(src) for key, src in FIELDS}, "wall_s": round(wall, 1),
            "load_1m_at_start": round(load, 2), "run_dir": str(out.relative_to(REPO))}


def summary(runs: list[dict]) -> dict:
    psnr = [r["psnr"] for r in runs]
    ci = paired_ci(np.array(psnr))
    return {"psnr_mean": statistics.fmean(psnr), "psnr_std": statistics.stdev(psnr) if len(psnr) > 1 else None,
            "psnr_mean_ci95": list(ci) if ci else None,
            "d_abs_o_mean_m": statistics.fmean(r["d_abs_o_m"] for r in runs),
            "wall_mean_s": statistics.fmean(r["wall_s"] for r in runs),
            "reference_psnr": REFERENCE_PSNR,
            "lower_beyond_noise": bool(ci is not None and ci[1] < REFERENCE_PSNR)}


def write_markdown(doc: dict, path: Path) -> None:
    lines = [f"# `make demo` x {len(doc['runs'])} (issue 19, issue 16)", "",
             f"Commit {str(doc['commit'])[:10]}; `{doc['command']}`: {len(doc['runs'])} runs of "
             f"`nbs-edge run --mock --config {doc['config']['config_file']}` one after another on the 2-core "
             "machine, nothing else running.", "",
             "| run | PSNR (dB) | SSIM | D-ABS-O (mm) | D-ABS (mm) | surface error (mm) | wall (s) | load |",
             "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(doc["runs"], 1):
        lines.append(f"| {i} | {r['psnr']:.2f} | {r['ssim']:.3f} | {1e3 * r['d_abs_o_m']:.2f} | "
                     f"{1e3 * r['d_abs_m']:.2f} | {1e3 * r['surface_error_m']:.2f} | {r['wall_s']:.0f} | "
                     f"{r['load_1m_at_start']:.1f} |")
    ci = doc["psnr_mean_ci95"]
    ci_text = f" [{ci[0]:.2f}, {ci[1]:.2f}] (95 % t-interval of the mean)" if ci else ""
    lines += ["", f"Mean PSNR {doc['psnr_mean']:.2f} dB{ci_text}, std {doc['psnr_std'] or math.nan:.2f}; "
              f"reference {doc['reference_psnr']} dB: "
              f"{'lower beyond noise' if doc['lower_beyond_noise'] else 'not lower beyond noise'}. "
              f"Mean D-ABS-O {1e3 * doc['d_abs_o_mean_m']:.2f} mm; mean wall time {doc['wall_mean_s']:.0f} s.", ""]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--config", default="examples/demo.toml")
    ap.add_argument("--name", default="demo", help="results file stem (e.g. demo-pearson for another config)")
    args = ap.parse_args(argv)
    console = Console()
    config = {"config_file": args.config, "text": (REPO / args.config).read_text(), "runs": args.runs}
    doc = provenance(["bench.demo", *(argv if argv is not None else sys.argv[1:])], config)
    root = REPO / "runs" / f"bench-{args.name}"
    runs = []
    for i in range(1, args.runs + 1):
        out = root / f"{str(doc['commit'])[:10]}-{i}"
        if out.exists():
            raise RuntimeError(f"bench.demo: {out} exists; move it away (a results run never writes over a run)")
        console.print(f"[dim]demo run {i}/{args.runs} -> {out.relative_to(REPO)} ...[/dim]")
        runs.append(run_once(args.config, out))
        r = runs[-1]
        console.print(f"run {i}: PSNR {r['psnr']:.2f} dB, D-ABS-O {1e3 * r['d_abs_o_m']:.2f} mm, {r['wall_s']:.0f} s")
    doc = {"runs": runs, **summary(runs), **doc}
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{args.name}.json").write_text(json.dumps(doc, indent=2) + "\n")
    write_markdown(doc, RESULTS_DIR / f"{args.name}.md")
    console.print((RESULTS_DIR / f"{args.name}.md").read_text())
    return doc


if __name__ == "__main__":
    main()
