"""The supervisor: one run of Next Best Sense on real devices or twins (ARCHITECTURE.md, "Data flow").

Tasks on the event loop: acquisition (selection -> move -> capture -> priors -> add), health (arm
faults, e-stop, training thread), status; training runs in its own thread (TrainingThread), so
capture and arm motion overlap with it. Every stage has a budget from ``supervisor.budgets``;
overruns become ``/events`` records. A critical failure stops the arm first, then training, then
checkpoints and closes the recording and the devices (lifecycle.run_main), and exits non-zero.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nbs_edge import registry
from nbs_edge.config import NbsConfig, config_to_toml
from nbs_edge.errors import ArmFaultError, DeviceOperationError, NbsEdgeError
from nbs_edge.hal.readings import RgbdFrame
from nbs_edge.planning.candidates import CandidateGenerator, CandidatePose
from nbs_edge.priors.pipeline import PriorPipeline
from nbs_edge.recording import SessionWriter
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor import report as rpt
from nbs_edge.supervisor.budgets import hard_budget, soft_budget
from nbs_edge.supervisor.events import Event, EventLog
from nbs_edge.supervisor.lifecycle import CleanupStep, Outcome, run_main
from nbs_edge.supervisor.policies import CriticalFailure, first_that_works, with_retries
from nbs_edge.supervisor.selection_stage import Selector
from nbs_edge.supervisor.session import (
    SessionPaths,
    read_state,
    record_view,
    recorded_views,
    write_state,
)
from nbs_edge.supervisor.training_thread import TrainingThread
from nbs_edge.supervisor.views import process_frame, training_view

log = logging.getLogger("nbs_edge.supervisor")


@dataclass
class RunStats:
    """Figures of one run (also in metrics.json)."""

    view_steps: list[int] = field(default_factory=list)  # training step at which each view was added
    # (step at move start, step at move end, the training thread's step cap during the move)
    move_windows: list[tuple[int, int, int]] = field(default_factory=list)
    acquisition_windows: list[tuple[float, float, int, int]] = field(default_factory=list)  # t0, t1, step0, step1
    selection_s: list[float] = field(default_factory=list)
    history: list[dict[str, float]] = field(default_factory=list)
    initial_positions: list[list[float]] = field(default_factory=list)
    chosen_positions: list[list[float]] = field(default_factory=list)
    candidate_positions: list[list[float]] = field(default_factory=list)
    initial_eval: dict[str, Any] | None = None


class Supervisor:
    """Owns the devices, the session recording, the trainer thread and the acquisition loop."""

    def __init__(self, cfg: NbsConfig, out_dir: Path, resume: bool = False, progress: bool = True,
                 on_devices: Any = None) -> None:
        """``on_devices(supervisor)`` is called once the devices exist (tests inject faults there)."""
        self.cfg = cfg
        self._on_devices = on_devices
        self.paths = SessionPaths(Path(out_dir))
        self.resume = resume
        self.progress = progress
        self.events = EventLog()
        self.stats = RunStats()
        self.context: dict[str, Any] = {}
        self.camera: Any = None
        self.arm: Any = None
        self.extra_devices: list[Any] = []
        self.writer: SessionWriter | None = None
        self.trainer: Trainer | None = None
        self.thread: TrainingThread | None = None
        self.support: Any = None
        self.pipeline: PriorPipeline | None = None
        self.selector: Selector | None = None
        self.metrics: dict[str, Any] = {}
        self._next_index = 0
        self._status: Any = None

    # ------------------------------------------------------------------ entry point

    async def run(self) -> Outcome:
        cleanup = [CleanupStep("stop arm", self._stop_arm), CleanupStep("stop training", self._stop_training),
                   CleanupStep("checkpoint", self._checkpoint_async), CleanupStep("close recording", self._close_writer),
                   CleanupStep("close devices", self._close_devices)]
        outcome = await run_main(self._main(), cleanup, self.cfg.supervisor.shutdown_timeout_s)
        if outcome.exit_code != 0:
            log.error("run ended: %s", outcome.reason)
        return outcome

    async def _main(self) -> None:
        self.paths.make()
        self._create_devices()  # config errors and absent devices fail here, before anything moves
        if self._on_devices is not None:
            self._on_devices(self)
        await self._connect_devices()
        self._open_recording()
        self.support = registry.runtime_support(self.cfg, self.context)
        if self.support is not None:
            self.support.attach(self.camera)
        self.pipeline = self._make_pipeline()
        self.selector = Selector(self.cfg, CandidateGenerator.from_config(self.cfg), seed=self.cfg.scene.seed)
        work = asyncio.create_task(self._work(), name="work")
        health = asyncio.create_task(self._health(), name="health")
        try:
            done, _ = await asyncio.wait({work, health}, return_when=asyncio.FIRST_COMPLETED)
            if health in done:  # health only ends by raising: a fault or an e-stop
                work.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await work
                health.result()
            await work
        finally:
            for t in (work, health):
                t.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.gather(work, health, return_exceptions=True)

    async def _work(self) -> None:
        if self.resume:
            await self._restore()
        else:
            await self._initial_views()
        await self._train_and_acquire()
        await self._finish()

    # ------------------------------------------------------------------ devices

    def _create_devices(self) -> None:
        self.camera = registry.create("camera", self.cfg, self.context)
        self.arm = registry.create("arm", self.cfg, self.context)
        for kind in ("tactile", "safety"):
            if getattr(self.cfg, kind).type != "none":
                self.extra_devices.append(registry.create(kind, self.cfg, self.context))  # type: ignore[arg-type]

    async def _connect_devices(self) -> None:
        for dev in (self.arm, self.camera, *self.extra_devices):
            await dev.connect()

    async def _stop_arm(self) -> None:
        if self.arm is not None and self.arm.connected:
            await self.arm.stop()

    async def _close_devices(self) -> None:
        from nbs_edge.hal.base import close_all

        await close_all([d for d in (self.arm, self.camera, *self.extra_devices) if d is not None])

    # ------------------------------------------------------------------ recording and state

    def _open_recording(self) -> None:
        self.paths.config.write_text(config_to_toml(self.cfg))
        path = self.paths.next_recording()
        self.writer = SessionWriter(path, self.cfg.recording, metadata={"kind": "nbs_session"})
        w = self.writer
        self.events.add_sink(lambda topic, payload, t: w.write_json(topic, payload, t, schema_name="nbs.Event")
                             if not w.closed else None)

    async def _close_writer(self) -> None:
        if self.writer is not None and not self.writer.closed:
            self.writer.close()

    def _save_state(self, finished: bool = False) -> None:
        assert self.trainer is not None
        write_state(self.paths, {"step": self.trainer.step_count, "views": [v.name for v in self.trainer.views],
                                 "view_steps": self.stats.view_steps, "finished": finished,
                                 "next_index": self._next_index})

    def _checkpoint(self) -> None:
        if self.trainer is None:
            return
        self.trainer.save_checkpoint(self.paths.checkpoint)
        self._save_state()

    async def _checkpoint_async(self) -> None:
        if self.trainer is None:
            return
        if self.thread is not None and self.thread.alive:
            await self.thread.call_between_steps(self._checkpoint)
        else:
            await asyncio.to_thread(self._checkpoint)

    async def _stop_training(self) -> None:
        if self.thread is not None:
            self.thread.stop()
            await asyncio.to_thread(self.thread.join, 30.0)

    # ------------------------------------------------------------------ priors

    def _make_pipeline(self) -> PriorPipeline:
        plugins: tuple[Any, Any, Any] = (None, None, None)
        if self.support is not None:
            plugins = self.support.prior_plugins()
        mono, masks, obj = plugins
        pcfg = self.cfg.priors
        return PriorPipeline.from_config(pcfg, mono if pcfg.mono_depth.type == "sim" else None,
                                         masks if pcfg.masks.type == "sim" else None,
                                         obj if pcfg.masks.type == "sim" else None)

    # ------------------------------------------------------------------ capture one view

    async def _move(self, cand: CandidatePose) -> Any:
        b = self.cfg.supervisor.budgets
        step0 = self._step()
        async with hard_budget("move", b.move_timeout_s, self.events):
            state = await self.arm.move_to_pose(cand.T_base_tcp, timeout=b.move_timeout_s)
        cap = self.thread.max_steps if self.thread is not None else step0
        self.stats.move_windows.append((step0, self._step(), cap))
        if self.writer is not None:
            self.writer.write_arm_state(state, self.cfg.arm.id)
        return state

    async def _capture(self, after_ns: int) -> RgbdFrame:
        b = self.cfg.supervisor.budgets

        async def attempt() -> RgbdFrame:
            async with hard_budget("capture", b.capture_timeout_s, self.events):
                while True:
                    frame = await self.camera.read(timeout=b.capture_timeout_s)
                    if frame.provenance.t_host_ns >= after_ns:  # taken after the move ended
                        return frame

        return await with_retries("capture", attempt, self.cfg.supervisor.capture_retries, self.events)

    async def _acquire(self, cand: CandidatePose, first: bool, kind: str) -> tuple[RgbdFrame, TrainingView, Any]:
        """Move, capture, priors; returns the frame, its TrainingView and priors."""
        await self._move(cand)
        frame = await self._capture(time.monotonic_ns())
        index = self._next_index
        self._next_index += 1
        assert self.pipeline is not None
        with soft_budget("priors", self.cfg.supervisor.budgets.acquisition_budget_s, self.events):
            pv, priors = await asyncio.to_thread(process_frame, self.pipeline, frame, index, self.support, first)
        view = training_view(frame, priors, f"{kind}-{index:03d}")
        assert self.writer is not None
        self.writer.write_json("/priors/report", priors.summary(), frame.provenance.t_host_ns,
                               schema_name="nbs.PriorsReport")
        return frame, view, (pv, priors)

    # ------------------------------------------------------------------ initial views

    async def _initial_views(self) -> None:
        cfg = self.cfg
        assert self.selector is not None
        n = cfg.supervisor.initial_views
        state = await self.arm.state()
        self.selector.set_pool(self.support.candidate_pool() if self.support is not None else None)
        cands = await asyncio.to_thread(self.selector.propose, state.joint_positions, 3 * n)
        if len(cands) < n:
            raise CriticalFailure(f"initial views: only {len(cands)} of {n} feasible poses found")
        views: list[TrainingView] = []
        prior_pairs = []
        for cand in cands:
            if len(views) >= n:
                break
            try:
                frame, view, pair = await self._acquire(cand, first=not views, kind="init")
            except DeviceOperationError as exc:
                if isinstance(exc, ArmFaultError):
                    raise
                self.events.emit(Event("fallback", "initial_views", f"pose skipped: {exc}"))
                continue
            self.selector.mark_taken(cand)
            record_view(self.writer, frame, view, cfg.camera.id, 0, "initial")  # type: ignore[arg-type]
            views.append(view)
            prior_pairs.append(pair)
            self.stats.initial_positions.append(view.T_world_camera[:3, 3].tolist())
        if len(views) < n:
            raise CriticalFailure(f"initial views: captured {len(views)} of {n}")
        assert self.pipeline is not None
        lifted = self.pipeline.lift([p[0] for p in prior_pairs], [p[1] for p in prior_pairs], seed=cfg.scene.seed)
        t = lifted.as_tensors()
        extras = torch.where(t["is_object"], 2.0, -2.0).reshape(-1, 1).float()
        model = Gaussians.create(t["means"], t["scales"], t["quats"], t["opacities"], t["colors"], extras,
                                 sh_degree=cfg.splat.sh_degree, extra_channels=1)
        self.trainer = Trainer(model, views, cfg.train, cfg.splat, seed=cfg.scene.seed)
        self.events.emit(Event("initialised", "lifting", f"{len(lifted)} Gaussians from {len(views)} views",
                               {"gaussians": len(lifted), "views": len(views)}))
        self._checkpoint()

    async def _restore(self) -> None:
        """Resume: checkpoint, then every recorded view the checkpoint does not hold."""
        state = read_state(self.paths)
        if not self.paths.checkpoint.is_file():
            raise CriticalFailure(f"{self.paths.root}: no checkpoint to resume from")
        model = Gaussians.empty(self.cfg.splat.sh_degree, 1)
        self.trainer = Trainer(model, [], self.cfg.train, self.cfg.splat, seed=self.cfg.scene.seed)
        await asyncio.to_thread(self.trainer.load_checkpoint, self.paths.checkpoint)
        have = {v.name for v in self.trainer.views}
        recovered = 0
        for path in self.paths.recordings()[:-1]:  # the last one is the file this run just opened
            for view in await asyncio.to_thread(recorded_views, path, self.cfg.camera.id):
                if view.name not in have:
                    self.trainer.add_view(view)
                    have.add(view.name)
                    recovered += 1
        self.stats.view_steps = list(state.get("view_steps", []))
        self._next_index = max(int(state.get("next_index", 0)), len(self.trainer.views))
        for v in self.trainer.views:
            (self.stats.initial_positions if v.name.startswith("init") else self.stats.chosen_positions).append(
                v.T_world_camera[:3, 3].tolist())
        self.events.emit(Event("resumed", "session", f"step {self.trainer.step_count}, {len(self.trainer.views)} views "
                               f"({recovered} recovered from the recording)",
                               {"step": self.trainer.step_count, "recovered_views": recovered}))

    # ------------------------------------------------------------------ training + acquisition

    def _step(self) -> int:
        return self.thread.step if self.thread is not None else (self.trainer.step_count if self.trainer else 0)

    def _on_step(self, step: int, result: Any) -> None:
        b = self.cfg.supervisor.budgets
        if result.seconds > b.step_soft_budget_s:
            self.events.emit(Event("overrun", "train_step", f"step {step} took {result.seconds:.3f} s",
                                   {"budget_s": b.step_soft_budget_s, "actual_s": result.seconds, "step": step}))
        if step % 10 == 0:
            self.stats.history.append({"step": step, "loss": result.loss, "gaussians": result.num_gaussians})
        if step % self.cfg.train.checkpoint_every == 0:
            self._checkpoint()
        if self._status is not None:
            self._status(step, result)

    def _step_fn(self) -> Any:
        assert self.trainer is not None
        return self.trainer.step()

    async def _train_and_acquire(self) -> None:
        cfg = self.cfg
        assert self.trainer is not None
        total = cfg.train.steps
        self.thread = TrainingThread(self._step_fn, total, cfg.splat.torch_threads, start_step=self.trainer.step_count,
                                     on_step=self._on_step)
        sup = cfg.supervisor
        done_views = len(self.stats.view_steps)
        selection_steps = [min(total - 1, sup.select_every * (k + 1)) for k in range(sup.views_to_add)]
        # training may run ahead of a pending acquisition only up to the next selection point, so a
        # slow acquisition delays the schedule instead of leaving a view untrained at the end
        caps = selection_steps[1:] + [total]
        with self._status_display(total) as status:
            self._status = status
            pending = [k for k in range(len(selection_steps)) if k >= done_views]
            self.thread.set_max_steps(caps[pending[0]] if pending else total)
            self.thread.start()
            for k in pending:
                await self._wait_for_step(selection_steps[k])
                if k == 0 and self.stats.initial_eval is None:
                    self.stats.initial_eval = await self._evaluate_heldout()
                await self._acquisition_round(k)
                self.thread.set_max_steps(caps[k + 1] if k + 1 < len(caps) else total)
            self.thread.set_max_steps(total)
            while self.thread.alive and self.thread.step < total:
                await asyncio.sleep(0.05)
                self._raise_if_training_died()
            self._status = None
        await self._stop_training()
        self._raise_if_training_died()

    def _raise_if_training_died(self) -> None:
        if self.thread is not None and self.thread.error is not None:
            raise CriticalFailure(f"training failed at step {self.thread.step}: {self.thread.error}")

    async def _wait_for_step(self, step: int) -> None:
        assert self.thread is not None
        while self.thread.step < min(step, self.thread.max_steps):
            self._raise_if_training_died()
            if not self.thread.alive:
                return
            await asyncio.sleep(0.02)

    async def _acquisition_round(self, k: int) -> None:
        cfg = self.cfg
        assert self.trainer is not None and self.thread is not None and self.selector is not None
        t0, step0 = time.perf_counter(), self.thread.step
        state = await self.arm.state()
        cands = await asyncio.to_thread(self.selector.propose, state.joint_positions)
        if not cands:
            self.events.emit(Event("failure", "selection", "no feasible candidate pose; round skipped"))
            return
        snapshot, views, sh = await self.thread.call_between_steps(
            lambda: (self.trainer.snapshot(), list(self.trainer.views), self.trainer.active_sh_degree()))
        with soft_budget("selection", cfg.supervisor.budgets.selection_budget_s, self.events):
            outcome = await asyncio.to_thread(self.selector.select, snapshot, views, cands, self.camera.intrinsics, sh,
                                              cfg.supervisor.budgets.selection_budget_s)
        sel = outcome.selection
        self.stats.selection_s.append(sel.elapsed)
        self.stats.candidate_positions += [c.T_base_camera[:3, 3].tolist() for c in cands]
        assert self.writer is not None
        self.writer.write_json("/selection", {
            "round": k, "step": self.thread.step, "strategy": sel.strategy, "scores": sel.scores,
            "n_scored": sel.n_scored, "elapsed_s": sel.elapsed, "estimate": sel.estimate, "best": sel.best,
            "errors": {str(i): e for i, e in sel.errors.items()},
            "candidates": [c.T_base_camera.tolist() for c in cands]}, time.monotonic_ns(), schema_name="nbs.Selection")

        async def take(cand: CandidatePose):
            return await self._acquire(cand, first=False, kind="nbv")

        try:
            used, (frame, view, _pair) = await first_that_works("move", outcome.ranked, take, self.events)
        except DeviceOperationError as exc:
            self.events.emit(Event("failure", "acquisition", f"round {k} skipped: {exc}"))
            return
        self.selector.mark_taken(outcome.ranked[used])
        step_added = await self.thread.call_between_steps(lambda: (self.trainer.add_view(view), self.trainer.step_count)[1])
        record_view(self.writer, frame, view, cfg.camera.id, step_added, "nbv")
        self.stats.view_steps.append(step_added)
        self.stats.chosen_positions.append(view.T_world_camera[:3, 3].tolist())
        t1 = time.perf_counter()
        self.stats.acquisition_windows.append((t0, t1, step0, self.thread.step))
        self.events.emit(Event("view_added", "acquisition", f"{view.name} at step {step_added}",
                               {"step": step_added, "seconds": t1 - t0, "selection_s": sel.elapsed}))
        if t1 - t0 > cfg.supervisor.budgets.acquisition_budget_s:
            self.events.emit(Event("overrun", "acquisition", f"took {t1 - t0:.2f} s",
                                   {"budget_s": cfg.supervisor.budgets.acquisition_budget_s, "actual_s": t1 - t0}))
        await self.thread.call_between_steps(self._checkpoint)

    # ------------------------------------------------------------------ health

    async def _health(self) -> None:
        """Watch the arm and the safety box; on a fault stop the arm first, then end the run (raises)."""
        period = self.cfg.supervisor.health_period_s
        while True:
            await asyncio.sleep(period)
            try:
                st = self.arm.latest(max_age=max(5 * period, 2.0))
            except NbsEdgeError:
                st = await self.arm.state()
            reason = None
            if st.in_fault:
                reason = f"arm reports {st.mode.value}: {', '.join(st.faults) or 'fault'}"
            elif any(getattr(dev, "estopped", False) for dev in self.extra_devices):
                reason = "safety I/O: emergency stop"
            if reason is not None:
                self.events.emit(Event("failure", "health", reason))
                await self._stop_arm()
                raise CriticalFailure(reason)

    # ------------------------------------------------------------------ end of run

    async def _evaluate_heldout(self) -> dict[str, Any] | None:
        if self.support is None or self.trainer is None:
            return None
        views = await asyncio.to_thread(self._heldout_views)
        if not views:
            return None
        assert self.thread is not None
        snapshot = await self.thread.call_between_steps(self.trainer.snapshot)
        from nbs_edge.splat.metrics import evaluate

        return await asyncio.to_thread(evaluate, snapshot, views, None, None, self.trainer.backend)

    def _heldout_views(self) -> list[TrainingView]:
        if not hasattr(self, "_heldout"):
            hv = self.support.heldout_views(self.cfg.supervisor.heldout_views, seed=self.cfg.scene.seed)
            self._heldout = [TrainingView(h.color, h.camera, h.T_world_camera, depth=h.depth,
                                          object_mask=h.object_mask.astype(np.float32), name=h.name) for h in hv]
        return self._heldout

    async def _finish(self) -> None:
        assert self.trainer is not None
        self._checkpoint()
        self._save_state(finished=True)
        await asyncio.to_thread(self.trainer.export_ply, self.paths.ply)
        final = None
        if self.support is not None:
            from nbs_edge.splat.metrics import evaluate

            views = await asyncio.to_thread(self._heldout_views)
            final = await asyncio.to_thread(evaluate, self.trainer.snapshot(), views, None, None, self.trainer.backend)
        self.metrics = self._metrics(final)
        rpt.write_metrics(self.paths.metrics, self.metrics)
        await asyncio.to_thread(self._figures)
        if self.writer is not None:
            self.writer.write_json("/metrics", {k: v for k, v in self.metrics.items() if k != "per_view"},
                                   time.monotonic_ns(), schema_name="nbs.Metrics")

    def _metrics(self, final: dict[str, Any] | None) -> dict[str, Any]:
        assert self.trainer is not None
        init = self.stats.initial_eval or {}
        m: dict[str, Any] = {
            "psnr": (final or {}).get("psnr", math.nan), "ssim": (final or {}).get("ssim", math.nan),
            "d_abs": (final or {}).get("d_abs", math.nan), "d_abs_o": (final or {}).get("d_abs_o", math.nan),
            "lpips": (final or {}).get("lpips", "skipped"),
            "initial_psnr": init.get("psnr", math.nan), "initial_ssim": init.get("ssim", math.nan),
            "views": len(self.trainer.views), "steps": self.trainer.step_count,
            "gaussians": self.trainer.model.num_gaussians, "view_steps": self.stats.view_steps,
            "selection_s": self.stats.selection_s, "strategy": self.cfg.fisher.strategy,
            "heldout_views": (final or {}).get("views", 0),
            "overruns": len(self.events.of_kind("overrun")), "fallbacks": len(self.events.of_kind("fallback")),
            "steps_per_s_during_acquisition": self._rate_during_acquisition(),
        }
        return m

    def _rate_during_acquisition(self) -> float:
        w = self.stats.acquisition_windows
        steps = sum(s1 - s0 for _, _, s0, s1 in w)
        secs = sum(t1 - t0 for t0, t1, _, _ in w)
        return steps / secs if secs > 0 else math.nan

    def _figures(self) -> None:
        r = self.paths.report
        if self.stats.history:
            rpt.plot_training_curves(self.stats.history, self.stats.view_steps, r / "training_curves.png")
        rpt.plot_views_on_sphere(self.cfg.scene.object_center, np.array(self.stats.initial_positions).reshape(-1, 3),
                                 np.array(self.stats.chosen_positions).reshape(-1, 3),
                                 np.array(self.stats.candidate_positions).reshape(-1, 3), r / "views_on_sphere.png")
        if self.support is not None and self.trainer is not None:
            views = self._heldout_views()[:4]
            model = self.trainer.snapshot()
            rows, titles = [], []
            with torch.no_grad():
                for v in views:
                    out = model.render(v.raster_camera, extras=False, backend=self.trainer.backend)
                    rows.append([out.color[..., :3].clamp(0, 1).numpy(), v.image.numpy(),
                                 out.depth_normalized.numpy(), v.depth.numpy()])
                    titles.append(v.name)
            if rows:
                rpt.plot_image_grid(rows, titles, r / "renders_vs_gt.png",
                                    ["render", "ground truth", "depth (render)", "depth (truth)"])
        self._uncertainty_figure(r / "uncertainty.png")

    def _uncertainty_figure(self, path: Path) -> None:
        from nbs_edge.fisher.params import GaussianParams
        from nbs_edge.fisher.scoring import HTrain, ScoreWeights
        from nbs_edge.fisher.uncertainty import uncertainty_map

        assert self.trainer is not None and self.selector is not None
        model = self.trainer.snapshot()
        views = list(self.trainer.views)
        strategy = self.selector.strategy
        if not hasattr(strategy, "hessian") or not views:
            return
        h_train = None
        for v in views:
            h = strategy.hessian(GaussianParams.from_model(model, v.raster_camera), v.raster_camera)
            h_train = h_train or HTrain(h.num_gaussians, int(h.rgb.shape[1]))
            h_train.add(h)
        targets = self._heldout_views()[:3] if self.support is not None else views[:3]
        maps = [uncertainty_map(GaussianParams.from_model(model, v.raster_camera), h_train, v.raster_camera,
                                ScoreWeights.from_config(self.cfg.fisher), self.cfg.fisher.lambda_).numpy()
                for v in targets]
        rpt.plot_image_grid([[np.log10(m + 1e-12) for m in maps]], ["uncertainty (log10)"], path)

    # ------------------------------------------------------------------ status line

    @contextlib.contextmanager
    def _status_display(self, total: int):  # noqa: ANN202
        if not self.progress:
            yield None
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("[bold]train"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TextColumn("{task.fields[status]}"), TimeElapsedColumn(), transient=False) as prog:
            task = prog.add_task("train", total=total, completed=self._step(), status="")

            def update(step: int, result: Any) -> None:
                if step % 5:
                    return
                sel = f"{self.stats.selection_s[-1]:.2f}s" if self.stats.selection_s else "-"
                prog.update(task, completed=step, status=f"loss {result.loss:.4f} | G {result.num_gaussians} | "
                                                          f"views {len(self.trainer.views)} | sel {sel}")

            yield update
