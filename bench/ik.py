"""Batched Gen3 IK throughput on candidate-view targets.

    python -m bench.ik [--quick] [--threads 2]

Targets are the TCP poses of candidate camera views sampled with the default planning config
(object at scene.object_center, hand-eye from config): a realistic mix of reachable and
unreachable targets. Reports solves/s (targets per second, feasibility verified) per batch size and
the ratio to solving the same targets one at a time, measured in the same run.
Writes bench/results/ik.json: a list of {batch, solves_per_s, ms_per_batch, feasible_fraction,
sequential_solves_per_s, speedup_vs_sequential}.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table

from bench.common import median, set_threads, time_runs, write_results
from nbs_edge.config import NbsConfig
from nbs_edge.planning.candidates import camera_to_tcp, sample_camera_poses
from nbs_edge.planning.kinematics import Gen3Kinematics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small batches, few runs (under a minute)")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    threads = set_threads(args.threads)
    cfg = NbsConfig()
    kin = Gen3Kinematics(cfg.planning)
    batches = [10, 50] if args.quick else [10, 50, 200]
    runs = 2 if args.quick else 5
    rng = np.random.default_rng(0)
    rows = []
    table = Table(title=f"Gen3 IK, {cfg.planning.ik_retries} retries, {threads} threads")
    for col in ("batch", "solves/s", "ms/batch", "feasible", "sequential solves/s", "speedup"):
        table.add_column(col, justify="right")
    for batch in batches:
        T_cam = sample_camera_poses(cfg.scene.object_center, cfg.planning, batch, rng)
        targets = camera_to_tcp(T_cam, np.asarray(cfg.hand_eye.T_tcp_camera))
        feasible = kin.ik(targets).feasible.mean()
        ms = median(time_runs(lambda t=targets: kin.ik(t), runs=runs, warmup=1))
        seq_targets = targets[: min(batch, 10)]
        seq_ms = median(time_runs(lambda t=seq_targets: [kin.ik(x) for x in t], runs=max(1, runs // 2), warmup=0))
        seq_rate = len(seq_targets) / (seq_ms / 1e3)
        rate = batch / (ms / 1e3)
        rows.append({"batch": batch, "solves_per_s": rate, "ms_per_batch": ms, "feasible_fraction": float(feasible),
                     "sequential_solves_per_s": seq_rate, "speedup_vs_sequential": rate / seq_rate,
                     "retries": cfg.planning.ik_retries, "threads": threads})
        table.add_row(str(batch), f"{rate:.0f}", f"{ms:.1f}", f"{feasible:.2f}", f"{seq_rate:.0f}",
                      f"{rate / seq_rate:.1f}x")
    Console().print(table)
    print(f"wrote {write_results('ik', rows)}")


if __name__ == "__main__":
    main()
