"""Where a training step's time goes: phases and the torch profiler's top operations, written beside the results.

    python -m bench.train_profile [--gaussians 10000] [--steps 40]

The step of bench.train (full NBS loss set, SH degree 3 after the warm-up and the first densification, kernel
backend, torch on 1 thread, the kernel on all cores) split into render forward, loss forward, backward (render
and losses), optimizer and densification bookkeeping (``StepResult.phases``, medians of --steps steps), then
the torch profiler's
operations by self CPU time over the same number of steps. The native calls show as their autograd Functions
(_ProjectFunction, _ShFunction, _CompositeFunction, _ImageLosses and their backwards). Writes
bench/results/train_profile.md.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402

import torch  # noqa: E402
from torch.profiler import ProfilerActivity, profile  # noqa: E402

from bench.common import RESULTS_DIR, git_commit, median, set_threads  # noqa: E402
from bench.train import WARMUP_STEPS, make_scene, make_trainer  # noqa: E402
from nbs_edge.splat.model import Gaussians  # noqa: E402
from nbs_edge.splat.trainer import PHASES, Trainer  # noqa: E402


def phase_times(trainer: Trainer, steps: int) -> dict[str, float]:
    """Median ms of each phase of ``steps`` training steps (``StepResult.phases``)."""
    results = [trainer.step() for _ in range(steps)]
    return {name: median([1e3 * r.phases[name] for r in results]) for name in PHASES}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaussians", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--threads", type=int, default=None, help="the kernel's OpenMP threads (default: all cores)")
    args = ap.parse_args()
    threads = set_threads(args.threads)
    torch.set_num_threads(1)
    gt, views = make_scene(args.gaussians)
    trainer = make_trainer(gt, views, "kernel", 1)
    trainer.splat.raster_threads = threads
    for _ in range(WARMUP_STEPS):
        trainer.step()
    phases = phase_times(trainer, args.steps)
    total = sum(phases.values())
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.steps):
            trainer.step()
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25)
    model: Gaussians = trainer.model
    lines = [f"# Training step profile ({args.gaussians} Gaussians, 128x128, kernel backend)", "",
             f"commit {git_commit()}; torch 1 thread, kernel {threads} threads; load average "
             f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; model size {model.num_gaussians}; "
             f"{args.steps} steps after {WARMUP_STEPS} warm-up steps (`python -m bench.train_profile`).", "",
             "## Phases (median ms per step; backward includes the losses' backward)", "",
             "| phase | ms | share |", "|---|---|---|"]
    lines += [f"| {name} | {ms:.2f} | {ms / total:.0%} |" for name, ms in phases.items()]
    lines += [f"| total | {total:.2f} | |", "", "## torch profiler, top 25 operations by self CPU time", "", "```",
              table, "```", ""]
    path = RESULTS_DIR / "train_profile.md"
    path.write_text("\n".join(lines))
    print("\n".join(lines[:16]))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
