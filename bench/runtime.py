"""Supervisor overhead: training steps/s inside the runtime vs the bare trainer, and during view acquisition.

    python -m bench.runtime [--quick] [--config examples/demo.toml] [--steps S] [--live]

1. ``nbs-edge run --mock`` in-process (``Supervisor`` on the sim twins, the demo config), with the
   end time of every training step and the time each selection decided recorded.
2. The bare trainer in the same process, afterwards: the supervisor's state right after lifting,
   the same views added at the same steps (so the same model sizes at the same steps), timed per step.

Figures (bench/results/runtime.json):

- ``overhead_ratio``: runtime steps/s / bare steps/s over the same steps, those the runtime trained
  outside view acquisition (median per-step time; the mean-rate ratio is given too);
- ``acquisition_ratio``: runtime steps/s inside acquisition windows (selection + move + capture +
  priors + add) / runtime steps/s outside them;
- ``decision_to_trained_s``: per added view, from the selection's decision to the end of the first
  step trained on the new view (split into decision -> added and added -> trained).

``--live``: every repeat runs the supervisor twice, alternating, without and with the live view
(Foxglove WebSocket server + browser viewer) and one Foxglove client connected that reads
everything; ``live_overhead_ratio`` = steps/s with the live view / steps/s without (outside
acquisition, median per-step time), ``live_run_time_ratio`` = run time without / with.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402

from bench.common import RESULTS_DIR, git_commit  # noqa: E402
from nbs_edge.cli.run_cmd import build_config  # noqa: E402
from nbs_edge.config import NbsConfig, parse_config  # noqa: E402
from nbs_edge.splat.model import Gaussians  # noqa: E402
from nbs_edge.splat.threads import apply_thread_config  # noqa: E402
from nbs_edge.splat.trainer import Trainer  # noqa: E402
from nbs_edge.supervisor.runtime import Supervisor  # noqa: E402

DEMO_CONFIG = Path(__file__).resolve().parents[1] / "examples" / "demo.toml"
QUICK = {  # like tests/hil/conftest.py: a tiny scene, few steps
    "camera": {"type": "sim", "width": 64, "height": 48, "fps": 10.0},
    "arm": {"type": "sim"},
    "sim": {"move_speed_scale": 4.0},
    "priors": {"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}, "lifting": {"fraction": 0.05}},
    "train": {"steps": 240, "checkpoint_every": 1000, "densify": {"warmup_steps": 40, "every": 40}},
    "supervisor": {"initial_views": 3, "select_every": 60, "views_to_add": 3, "heldout_views": 2},
    "planning": {"candidates": 4},
}


class TimedSupervisor(Supervisor):
    """The supervisor, keeping the trainer's state right after lifting (the bare replay starts there).

    Step end times, selection decisions and stage timings are the supervisor's own figures
    (``stats.step_ends``, ``stats.decisions``, ``stats.stage_s``)."""

    def __init__(self, cfg: NbsConfig, out_dir: Path, live: Any = None) -> None:
        super().__init__(cfg, out_dir, progress=False, live=live)
        self.initial_state: dict | None = None
        self.live_messages = 0  # messages the connected live client received

    async def _train_and_acquire(self) -> None:
        assert self.trainer is not None
        self.initial_state = self.trainer.state_dict()
        await super()._train_and_acquire()


@dataclass
class StepLog:
    """Per-step end times; ``ends[s]`` is when step s (1-based, as the supervisor counts) ended."""

    ends: dict[int, float]

    def durations(self, steps: list[int]) -> list[float]:
        """Duration of each step in ``steps`` whose previous step also ended (s)."""
        return [self.ends[s] - self.ends[s - 1] for s in steps if s in self.ends and s - 1 in self.ends]


def step_windows(windows: list[tuple[float, float, int, int]], ends: dict[int, float]) -> set[int]:
    """Steps that ended inside any acquisition window (t0, t1, step0, step1)."""
    inside = set()
    for t0, t1, _, _ in windows:
        inside |= {s for s, t in ends.items() if t0 < t <= t1}
    return inside


def rate(durations: list[float]) -> float:
    return len(durations) / sum(durations) if durations and sum(durations) > 0 else float("nan")


def median_rate(durations: list[float]) -> float:
    return 1.0 / statistics.median(durations) if durations else float("nan")


def acquisition_rates(windows: list[tuple[float, float, int, int]], log: StepLog) -> tuple[float, float, int, int]:
    """(steps/s inside windows, steps/s outside, steps inside, steps outside) over the training phase.

    Inside: steps ended in windows / total window time. Outside: the other steps / the rest of the
    time between the first and the last step end."""
    times = sorted(log.ends.values())
    if len(times) < 2:
        return float("nan"), float("nan"), 0, 0
    inside = step_windows(windows, log.ends)
    t_in = sum(min(t1, times[-1]) - max(t0, times[0]) for t0, t1, _, _ in windows if t1 > times[0])
    t_out = (times[-1] - times[0]) - t_in
    n_in = len(inside)
    n_out = len(log.ends) - 1 - n_in
    return (n_in / t_in if t_in > 0 else float("nan"), n_out / t_out if t_out > 0 else float("nan"), n_in, n_out)


def bare_replay(sup: TimedSupervisor) -> StepLog:
    """The bare trainer from the supervisor's post-lifting state, views added at the same steps."""
    assert sup.trainer is not None and sup.initial_state is not None
    cfg = sup.cfg
    trainer = Trainer(Gaussians.empty(cfg.splat.sh_degree, 1), [], cfg.train, cfg.splat, seed=cfg.scene.seed)
    trainer.load_state_dict(sup.initial_state)
    n_init = len(trainer.views)
    added = list(sup.trainer.views[n_init:])
    at = dict(zip(sup.stats.view_steps, added, strict=True))
    ends: dict[int, float] = {}
    total = sup.trainer.step_count
    ends[trainer.step_count] = time.perf_counter()
    while trainer.step_count < total:
        if trainer.step_count in at:
            trainer.add_view(at.pop(trainer.step_count))
        trainer.step()
        ends[trainer.step_count] = time.perf_counter()
    return StepLog(ends)


def _fresh_trainer(cfg: NbsConfig, state: dict) -> Trainer:
    trainer = Trainer(Gaussians.empty(cfg.splat.sh_degree, 1), [], cfg.train, cfg.splat, seed=cfg.scene.seed)
    trainer.load_state_dict(state)
    return trainer


def _timed_steps(trainer: Trainer, steps: int) -> list[float]:
    ends = [time.perf_counter()]
    for _ in range(steps):
        trainer.step()
        ends.append(time.perf_counter())
    return list(np.diff(ends))


async def _in_thread(cfg: NbsConfig, state: dict, steps: int, devices: tuple[str, ...]) -> list[float]:
    """Steps in a TrainingThread while the event loop serves ``devices`` (connected sim twins, streaming)."""
    from nbs_edge import registry
    from nbs_edge.hal.base import close_all
    from nbs_edge.supervisor.training_thread import TrainingThread

    context: dict[str, Any] = {}
    devs = [registry.create(kind, cfg, context) for kind in devices]  # type: ignore[arg-type]
    for d in devs:
        await d.connect()
    trainer = _fresh_trainer(cfg, state)
    ends: list[float] = []
    thread = TrainingThread(trainer.step, steps, on_step=lambda _s, _r: ends.append(time.perf_counter()))
    try:
        thread.start()
        await thread.wait_for_step(steps)  # as the supervisor waits
        thread.stop()
        await asyncio.to_thread(thread.join, 30.0)
    finally:
        await close_all(devs)
    return list(np.diff(ends))


def attribution(cfg: NbsConfig, state: dict, steps: int, repeats: int) -> dict[str, float]:
    """Median steps/s of the same model (``state``) under each ingredient of the runtime, interleaved."""
    variants = {
        "bare": lambda: _timed_steps(_fresh_trainer(cfg, state), steps),
        "thread": lambda: asyncio.run(_in_thread(cfg, state, steps, ())),
        "thread+camera": lambda: asyncio.run(_in_thread(cfg, state, steps, ("camera",))),
        "thread+camera+arm": lambda: asyncio.run(_in_thread(cfg, state, steps, ("camera", "arm"))),
    }
    got: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            got[name] += fn()[1:]  # the first step after a restore warms caches
    return {name: median_rate(d) for name, d in got.items()}


def latencies(sup: TimedSupervisor, log: StepLog) -> list[dict[str, float]]:
    """Per added view: selection decision -> added -> end of the first step trained on it (s)."""
    out = []
    windows = sup.stats.acquisition_windows
    for k, (decided, step_added) in enumerate(zip(sup.stats.decisions, sup.stats.view_steps, strict=False)):
        trained = log.ends.get(step_added + 1)  # the trainer trains a new view next
        added = windows[k][1] if k < len(windows) else float("nan")  # window end: just after add + record
        if trained is None:
            continue
        out.append({"view": k, "step_added": step_added, "decision_to_added_s": added - decided,
                    "added_to_trained_s": trained - added, "decision_to_trained_s": trained - decided})
    return out


def one_pair(cfg: NbsConfig, live: bool = False) -> tuple[TimedSupervisor, StepLog, StepLog, float]:
    """One runtime run, then its bare replay right after it: (supervisor, runtime log, bare log, run seconds).

    ``live``: with the live view on and one Foxglove client connected, reading every topic."""
    with tempfile.TemporaryDirectory(prefix="nbs_runtime_") as tmp, contextlib.ExitStack() as stack:
        view = client = None
        if live:
            from bench.live_client import BackgroundClient
            from nbs_edge.config import LiveConfig
            from nbs_edge.supervisor.live_view import LiveView

            view = stack.enter_context(LiveView.start(LiveConfig(enabled=True, port=0, viewer_port=0)))
            client = BackgroundClient(f"ws://127.0.0.1:{view.sink.port}", 3600.0)
            time.sleep(0.5)
        sup = TimedSupervisor(cfg, Path(tmp) / "session", view)
        t0 = time.perf_counter()
        outcome = asyncio.run(sup.run())
        run_s = time.perf_counter() - t0
        if view is not None:
            view.close()
            got = client.join(30.0)
            sup.live_messages = sum(len(v) for v in got.messages.values())
    if outcome.exit_code != 0:
        raise SystemExit(f"runtime benchmark: the supervisor run failed: {outcome.reason}")
    bare = bare_replay(sup) if not live else StepLog({})  # the live runs are compared with the plain ones
    return sup, StepLog({s: t for t, s, _ in sup.stats.step_ends}), bare, run_s


def pair_figures(sup: TimedSupervisor, runtime: StepLog, bare: StepLog) -> dict[str, float]:
    inside = step_windows(sup.stats.acquisition_windows, runtime.ends)
    outside_steps = [s for s in sorted(runtime.ends) if s not in inside and s - 1 in runtime.ends]
    rt_out, bare_out = runtime.durations(outside_steps), bare.durations(outside_steps)
    all_steps = sorted(runtime.ends)
    rate_in, rate_out, n_in, n_out = acquisition_rates(sup.stats.acquisition_windows, runtime)
    return {"overhead_ratio": median_rate(rt_out) / median_rate(bare_out),
            "overhead_ratio_mean_rate": rate(rt_out) / rate(bare_out),
            "overall_ratio": rate(runtime.durations(all_steps)) / rate(bare.durations(all_steps)),
            "acquisition_ratio": rate_in / rate_out,
            "runtime_steps_per_s_outside": median_rate(rt_out), "bare_steps_per_s": median_rate(bare_out),
            "steps_per_s_during_acquisition": rate_in, "steps_per_s_outside_acquisition": rate_out,
            "steps_in_acquisition": n_in, "steps_outside_acquisition": n_out}


def live_figures(plain: tuple[TimedSupervisor, StepLog, float], live: tuple[TimedSupervisor, StepLog, float]
                 ) -> dict[str, float]:
    """Steps/s outside acquisition with the live view / without it, and run time without / with."""
    rates = []
    for sup, log, _ in (plain, live):
        inside = step_windows(sup.stats.acquisition_windows, log.ends)
        rates.append(median_rate(log.durations([s for s in sorted(log.ends) if s not in inside and s - 1 in log.ends])))
    return {"live_overhead_ratio": rates[1] / rates[0], "live_run_time_ratio": plain[2] / live[2],
            "live_messages_received": live[0].live_messages}


def run(cfg: NbsConfig, console: Console, attribution_steps: int = 0, repeats: int = 3, live: bool = False) -> dict:
    """``repeats`` pairs (runtime run, then its bare replay), alternating; figures are medians over pairs.
    ``live``: each repeat also runs with the live view (and one client), alternating with the plain run."""
    pairs, live_pairs = [], []
    for r in range(repeats):
        sup, runtime, bare, run_s = one_pair(cfg)
        fig = pair_figures(sup, runtime, bare)
        pairs.append((sup, runtime, fig, run_s))
        console.print(f"pair {r + 1}/{repeats}: {len(runtime.ends)} steps, {len(sup.stats.view_steps)} views, "
                      f"{run_s:.0f} s; overhead {fig['overhead_ratio']:.3f}, acquisition {fig['acquisition_ratio']:.3f}")
        if live:
            lsup, lruntime, _, lrun_s = one_pair(cfg, live=True)
            lf = live_figures((sup, runtime, run_s), (lsup, lruntime, lrun_s))
            live_pairs.append(lf)
            console.print(f"  with the live view and a client: {lrun_s:.0f} s, {lsup.live_messages} messages received;"
                          f" steps/s ratio {lf['live_overhead_ratio']:.3f}, run time ratio "
                          f"{lf['live_run_time_ratio']:.3f}")
    med = {k: statistics.median(p[2][k] for p in pairs) for k in pairs[0][2]}
    if live_pairs:
        med.update({k: statistics.median(p[k] for p in live_pairs) for k in live_pairs[0]})
    sup, runtime, _, run_s = pairs[-1]
    lat = latencies(sup, runtime)
    gaussians = [g for _, _, g in sup.stats.step_ends]
    result = {
        **med, "pairs": [p[2] for p in pairs], "repeats": repeats, "live_pairs": live_pairs,
        "acquisition_windows_s": [t1 - t0 for t0, t1, _, _ in sup.stats.acquisition_windows],
        "selection_s": sup.stats.selection_s, "stage_s": sup.stats.stage_s,
        "decision_to_trained_s": [x["decision_to_trained_s"] for x in lat],
        "decision_to_trained_median_s": statistics.median([x["decision_to_trained_s"] for x in lat]) if lat else None,
        "latency": lat, "view_steps": sup.stats.view_steps, "steps": cfg.train.steps,
        "image": f"{cfg.camera.width}x{cfg.camera.height}", "camera_fps": cfg.camera.fps,
        "gaussians_start_end": [gaussians[0], gaussians[-1]] if gaussians else None,
        "torch_threads": cfg.splat.torch_threads, "fisher": cfg.fisher.strategy,
        "supervisor_run_s": [p[3] for p in pairs], "psnr": [p[0].metrics.get("psnr") for p in pairs],
        "initial_psnr": sup.metrics.get("initial_psnr"), "load_avg": list(os.getloadavg()),
        "selection_budget_s": cfg.supervisor.budgets.selection_budget_s, "hessian": cfg.fisher.method,
        "commit": git_commit(),
    }
    if attribution_steps:
        assert sup.trainer is not None
        parts = attribution(cfg, sup.trainer.state_dict(), attribution_steps, 3)
        result["attribution_steps_per_s"] = parts
        console.print("attribution (median steps/s, final model): "
                      + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a tiny scene and schedule (same code path)")
    ap.add_argument("--config", type=Path, default=DEMO_CONFIG, help="run config (default: the demo's)")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--name", default=None, help="results file stem (default runtime / runtime_quick)")
    ap.add_argument("--attribution", type=int, default=0, metavar="STEPS",
                    help="also time STEPS steps x 3 of the final model: bare, in the training thread, "
                         "+ camera twin streaming, + arm twin (where the overhead comes from)")
    ap.add_argument("--torch-threads", type=int, default=None, help="override splat.torch_threads (runtime and bare)")
    ap.add_argument("--camera-fps", type=float, default=None, help="override camera.fps (the twin's stream rate)")
    ap.add_argument("--repeats", type=int, default=None, help="runtime/bare pairs, alternating (default 3, quick 2)")
    ap.add_argument("--live", action="store_true", help="also run with the live view and one connected client, "
                    "alternating with the plain runs (live_overhead_ratio)")
    args = ap.parse_args()
    console = Console()
    if args.quick:
        data = {k: dict(v) for k, v in QUICK.items()}
        if args.steps:
            data["train"] = {**data["train"], "steps": args.steps}
        cfg = parse_config(data)
    else:
        cfg = build_config(args.config, True, None, None, args.steps)
    if args.torch_threads is not None:
        cfg.splat.torch_threads = args.torch_threads
    if args.camera_fps is not None:
        cfg.camera.fps = args.camera_fps
    apply_thread_config(cfg.splat)  # the bare baseline's threads (the supervisor's run sets the same)
    result = run(cfg, console, args.attribution, args.repeats or (2 if args.quick else 3), args.live)
    name = args.name or ("runtime_quick" if args.quick else "runtime") + ("_live" if args.live else "")
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(result, indent=2, default=_jsonable) + "\n")
    ok_o = result["overhead_ratio"] >= 0.90
    ok_a = result["acquisition_ratio"] >= 0.70
    console.print(f"overhead: runtime {result['runtime_steps_per_s_outside']:.2f} vs bare {result['bare_steps_per_s']:.2f} "
                  f"steps/s -> [bold]{result['overhead_ratio']:.3f}[/] ({'ok' if ok_o else 'MISSED'} >= 0.90); "
                  f"mean-rate ratio {result['overhead_ratio_mean_rate']:.3f}, whole run {result['overall_ratio']:.3f}")
    console.print(f"acquisition: {result['steps_per_s_during_acquisition']:.2f} vs "
                  f"{result['steps_per_s_outside_acquisition']:.2f} steps/s -> [bold]{result['acquisition_ratio']:.3f}[/] "
                  f"({'ok' if ok_a else 'MISSED'} >= 0.70)")
    if args.live:
        ok_l = result["live_overhead_ratio"] >= 0.90
        console.print(f"live view with one client: steps/s ratio [bold]{result['live_overhead_ratio']:.3f}[/] "
                      f"({'ok' if ok_l else 'MISSED'} >= 0.90), run time ratio {result['live_run_time_ratio']:.3f}")
    if result["decision_to_trained_s"]:
        console.print("decision -> trained on: " + ", ".join(f"{x:.2f}" for x in result["decision_to_trained_s"])
                      + f" s (median {result['decision_to_trained_median_s']:.2f} s)")
    console.print(f"wrote {RESULTS_DIR / name}.json")


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


if __name__ == "__main__":
    main()
