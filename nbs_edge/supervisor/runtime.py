"""The supervisor: one run of Next Best Sense on a rig of real devices or twins (ARCHITECTURE.md).

It holds the :class:`~nbs_edge.hal.rig.Rig` and runs an ``asyncio.TaskGroup`` of two tasks: work
(bootstrap -> training with selection rounds -> finish) and health (arm faults, e-stop, training
watchdog, sd_notify). Training runs in its own thread (TrainingThread), so capture and arm motion
overlap with it. Every stage has a budget from ``supervisor.budgets``; overruns become
``/events`` records. A critical failure stops the arm first, then training, then checkpoints
and closes the recording and the devices (lifecycle.run_main), and exits non-zero.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nbs_edge import registry
from nbs_edge.config import NbsConfig, config_to_toml
from nbs_edge.errors import NbsEdgeError
from nbs_edge.hal.rig import Rig
from nbs_edge.priors.pipeline import PriorPipeline
from nbs_edge.recording import SessionWriter
from nbs_edge.splat.threads import apply_thread_config
from nbs_edge.storage import atomic_write_text, check_free_space, estimate_session_bytes
from nbs_edge.supervisor import bootstrap, depth_supervision, finish, visuals
from nbs_edge.supervisor.acquisition import Acquisition
from nbs_edge.supervisor.events import Event, EventLog
from nbs_edge.supervisor.lifecycle import CleanupStep, Outcome, run_main
from nbs_edge.supervisor.live_view import LiveView
from nbs_edge.supervisor.monitor import RunMonitor
from nbs_edge.supervisor.notify import SystemdNotifier
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.session import SessionPaths
from nbs_edge.supervisor.session_meta import session_metadata
from nbs_edge.supervisor.state import RunState, RunStats
from nbs_edge.supervisor.status import StatusDisplay
from nbs_edge.supervisor.touch_stage import TouchStage, touch_depth_model, touch_schedule
from nbs_edge.supervisor.training_thread import TrainingThread

log = logging.getLogger("nbs_edge.supervisor")


class Supervisor:
    """Owns the rig, the session recording, the trainer thread and the acquisition schedule."""

    def __init__(self, cfg: NbsConfig, out_dir: Path, resume: bool = False, progress: bool = True,
                 on_rig: Callable[[Supervisor], None] | None = None, rig: Rig | None = None,
                 notifier: SystemdNotifier | None = None, config_source: Path | None = None,
                 live: LiveView | None = None) -> None:
        """``rig`` defaults to ``registry.build_rig(cfg)``; ``on_rig(supervisor)`` is called once it
        exists, before anything connects (tests inject faults there). ``live``: the live view the session
        streams to (started by the caller, which closes it)."""
        self.cfg = cfg
        self.paths = SessionPaths(Path(out_dir))
        self.resume = resume
        self.progress = progress
        self.events = EventLog()
        self.notifier = notifier or SystemdNotifier()
        self._on_rig = on_rig
        self.rig = rig
        self.state: RunState | None = None
        self.acquisition: Acquisition | None = None
        self.metrics: dict[str, Any] = {}
        self.config_source = config_source
        self.live = live
        self.monitor: RunMonitor | None = None
        self._resume_plan: bootstrap.ResumePlan | None = None
        self.touch: TouchStage | None = None

    # the run's parts, for tests and benchmarks
    arm = property(lambda self: self.rig.arm if self.rig is not None else None)
    camera = property(lambda self: self.rig.camera if self.rig is not None else None)
    trainer = property(lambda self: self.state.trainer if self.state is not None else None)
    thread = property(lambda self: self.state.thread if self.state is not None else None)
    stats = property(lambda self: self.state.stats if self.state is not None else RunStats())

    # ------------------------------------------------------------------ entry point

    async def run(self) -> Outcome:
        apply_thread_config(self.cfg.splat)  # the run's entry point sets the thread counts
        cleanup = [CleanupStep("stop arm", self._stop_arm, before_forced_exit=True),
                   CleanupStep("stop training", self._stop_training),
                   CleanupStep("checkpoint", self._checkpoint), CleanupStep("close recording", self._close_writer),
                   CleanupStep("close devices", self._close_devices)]
        outcome = await run_main(self._main(), cleanup, self.cfg.supervisor.shutdown_timeout_s,
                                 on_signal=self._on_signal)
        self.notifier.stopping(outcome.reason)
        if outcome.exit_code != 0:
            log.error("run ended: %s", outcome.reason)
        return outcome

    def _notice_sink(self, dev: Any) -> Callable[[str, str, dict[str, Any]], None]:
        stage = f"{getattr(dev, 'kind', 'device')}:{dev.device_id}"
        return lambda kind, message, data: self.events.emit(Event(kind, stage, message, data))

    def _on_signal(self, name: str, count: int) -> None:
        what = {1: "stopping: arm first, then training, checkpoint, recording, devices",
                2: "ignored while cleanup runs"}.get(count, "forced exit once the arm stop is sent")
        self.events.emit(Event("stopped" if count == 1 else "signal", "lifecycle", f"{name}: {what}",
                               {"signal": name, "count": count}))

    async def _main(self) -> None:
        self.paths.make()
        rec = self.cfg.recording
        check_free_space(self.paths.root, estimate_session_bytes(self.cfg).total_bytes,
                         int(rec.free_space_margin_mb * (1 << 20)), refuse=rec.low_space == "refuse")
        self.cfg, fallback = depth_supervision.resolve(self.cfg)  # camera.depth_reliable = false: Pearson
        if fallback is not None:
            self.events.emit(fallback)
        if self.rig is None:  # config errors and absent devices fail here, before anything moves
            self.rig = registry.build_rig(self.cfg)
        run = self.state = RunState(self.cfg, self.paths, self.rig, self.events, self.config_source)
        touch_depth = touch_depth_model(self.cfg, self.rig) if self.cfg.supervisor.touches_to_add else None
        for dev in self.rig.devices:  # what devices notice on their own (a feedback link re-opened) -> /events
            if hasattr(dev, "set_notice_sink"):
                dev.set_notice_sink(self._notice_sink(dev))
        if self._on_rig is not None:
            self._on_rig(self)
        await self.rig.connect()
        if self.resume:  # read everything first: a resume that fails here has written nothing
            self._resume_plan = await asyncio.to_thread(bootstrap.plan_resume, run)
        self._open_recording(run)
        models = self.rig.truth.prior_models()
        twin = (models.mono_depth, models.masks, models.object_masker) if models is not None else (None, None, None)
        noise = (self.cfg.camera.depth_noise_base_m, self.cfg.camera.depth_noise_quadratic)
        run.pipeline = await asyncio.to_thread(PriorPipeline.from_config, self.cfg.priors, *twin, noise)
        self.acquisition = Acquisition(run)
        if touch_depth is not None:
            self.touch = TouchStage(run, self.acquisition.candidates.generator.kin, touch_depth)
        self.notifier.ready("devices up; " + ("resuming" if self.resume else "initial views"))
        try:
            async with asyncio.TaskGroup() as tg:
                health = tg.create_task(self._health(), name="health")

                async def work() -> None:
                    try:
                        await self._work()
                    finally:
                        health.cancel()

                tg.create_task(work(), name="work")
        except BaseExceptionGroup as group:  # the first failure is the run's reason
            raise _first_leaf(group) from None

    async def _work(self) -> None:
        run, acq = self.state, self.acquisition
        assert run is not None and acq is not None
        if self._resume_plan is not None:
            await bootstrap.restore(run, acq, self._resume_plan)
        else:
            await bootstrap.initial_views(run, acq)
        await self._train_and_acquire()
        self.metrics = await finish.finish(run, acq, self.monitor.psnr_history if self.monitor else ())

    # ------------------------------------------------------------------ training + the selection schedule

    def _on_step(self, step: int, result: Any) -> None:
        run = self.state
        assert run is not None
        b = self.cfg.supervisor.budgets
        run.stats.step_ends.append((time.perf_counter(), step, int(result.num_gaussians)))
        if result.seconds > b.step_soft_budget_s:
            self.events.emit(Event("overrun", "train_step", f"step {step} took {result.seconds:.3f} s",
                                   {"budget_s": b.step_soft_budget_s, "actual_s": result.seconds, "step": step}))
        if step % 10 == 0:
            run.stats.history.append({"step": step, "loss": result.loss, "gaussians": result.num_gaussians})
        if step % self.cfg.train.checkpoint_every == 0:
            run.checkpoint()
        if self._status is not None:
            self._status.update(step, result)

    _status: StatusDisplay | None = None

    async def _acquisition_round(self, k: int) -> None:
        assert self.acquisition is not None
        await self.acquisition.round(k)

    async def _touch_round(self, k: int) -> None:
        assert self.touch is not None
        await self.touch.round(k)

    async def _train_and_acquire(self) -> None:
        run, cfg = self.state, self.cfg
        assert run is not None and run.trainer is not None
        total, sup = cfg.train.steps, cfg.supervisor
        thread = run.thread = TrainingThread(run.trainer.step, total, start_step=run.trainer.step_count,
                                             on_step=self._on_step)
        selection_steps = [min(total - 1, sup.select_every * (k + 1)) for k in range(sup.views_to_add)]
        # the pending rounds: views first, then touches (touch_stage.py), each at its selection step
        rounds = [(s, k, self._acquisition_round) for k, s in enumerate(selection_steps)
                  if k >= len(run.stats.view_steps)]
        rounds += [(s, j, self._touch_round) for j, s in enumerate(touch_schedule(cfg))
                   if j >= len(run.stats.touch_steps)]
        # training may run ahead of a pending round only up to the next selection point, so a slow
        # acquisition delays the schedule instead of leaving a view untrained at the end
        caps = [s for s, _, _ in rounds[1:]] + [total]
        self.monitor = RunMonitor(run, self.live.viewer if self.live is not None else None)
        with StatusDisplay(self, total) as status:
            self._status = status
            thread.set_max_steps(caps[0])
            thread.start()
            monitor = asyncio.create_task(self.monitor.run_while(thread), name="monitor")
            try:
                for i, (at_step, k, do_round) in enumerate(rounds):
                    await self._wait_for_step(at_step)
                    if do_round == self._acquisition_round and k == 0 and run.stats.initial_eval is None:
                        run.stats.initial_eval = await finish.evaluate_heldout(run)
                    await do_round(k)
                    thread.set_max_steps(caps[i + 1] if i + 1 < len(caps) else total)
                thread.set_max_steps(total)
                await self._wait_for_step(total)
            finally:
                monitor.cancel()
            self._status = None
        await self._stop_training()
        self._raise_if_training_died()

    async def _wait_for_step(self, step: int) -> None:
        assert self.thread is not None
        await self.thread.wait_for_step(step)
        self._raise_if_training_died()

    def _raise_if_training_died(self) -> None:
        if self.thread is not None and self.thread.error is not None:
            raise CriticalFailure(f"training failed at step {self.thread.step}: {self.thread.error}")

    # ------------------------------------------------------------------ health

    async def _health(self) -> None:
        """Watch the arm and the safety box (on a fault: stop the arm first, then end the run by raising);
        tell systemd's watchdog that the run is alive while the training thread is not stuck."""
        period = self.cfg.supervisor.health_period_s
        watchdog_s = self.notifier.watchdog_s
        tick = min(period, watchdog_s / 3) if watchdog_s else period
        while True:
            await asyncio.sleep(tick)
            reason = await self._fault_reason()
            if reason is not None:
                self.events.emit(Event("failure", "health", reason))
                await self._stop_arm()
                raise CriticalFailure(reason)
            if watchdog_s is not None and self._training_alive(watchdog_s / 2):
                self.notifier.watchdog()

    async def _fault_reason(self) -> str | None:
        assert self.rig is not None
        arm = self.rig.arm
        try:
            st = arm.latest(max_age=max(5 * self.cfg.supervisor.health_period_s, 2.0))
        except NbsEdgeError:
            st = await arm.state()
        if st.in_fault:
            return f"arm reports {st.mode.value}: {', '.join(st.faults) or 'fault'}"
        if self.rig.estopped:
            return "safety I/O: emergency stop"
        return None

    def _training_alive(self, stuck_after_s: float) -> bool:
        """False while a training step has been running for longer than ``stuck_after_s``, or training died."""
        thread = self.thread
        if thread is None:
            return True
        return thread.error is None and thread.step_age_s() < stuck_after_s

    # ------------------------------------------------------------------ recording and cleanup

    def _open_recording(self, run: RunState) -> None:
        if not self.resume:  # the run folder's config never holds a secret; a resume keeps the file it found
            atomic_write_text(self.paths.config, config_to_toml(self.cfg, secrets=False), what="session config")
        w = run.writer = SessionWriter(self.paths.next_recording(), self.cfg.recording,
                                       metadata=session_metadata(self.cfg, resumed=self.resume),
                                       live=self.live.sink if self.live is not None else None)
        try:
            w.arm_tree = visuals.arm_tree(self.cfg)
        except NbsEdgeError as exc:  # the readings and /tf base -> tcp are still recorded
            log.warning("recording: no arm TF tree (%s)", exc)
        visuals.publish_robot(w)
        self.events.add_sink(lambda topic, payload, t: _record_event(w, topic, payload, t))

    async def _stop_arm(self) -> None:
        arm = self.arm
        if arm is not None and arm.connected:
            await arm.stop()
            log.info("arm '%s': stop sent", arm.device_id)

    async def _stop_training(self) -> None:
        if self.thread is not None:
            self.thread.stop()
            await asyncio.to_thread(self.thread.join, 30.0)

    async def _checkpoint(self) -> None:
        if self.state is not None:
            await self.state.checkpoint_async()

    async def _close_writer(self) -> None:
        w = self.state.writer if self.state is not None else None
        if w is not None and not w.closed:
            await asyncio.to_thread(w.close)

    async def _close_devices(self) -> None:
        if self.rig is not None:
            await self.rig.close()


_LOG_LEVELS = {"overrun": "warning", "fallback": "warning", "failure": "error", "signal": "warning"}


def _record_event(w: SessionWriter, topic: str, payload: dict[str, Any], t_ns: int) -> None:
    """An event as JSON on its topic and as a foxglove.Log line on ``/log`` (the Log panel)."""
    if w.closed:
        return
    w.write_json(topic, payload, t_ns, schema_name="nbs.Event")
    kind = str(payload.get("kind", ""))
    w.write_log(f"[{payload.get('stage', '')}] {kind}: {payload.get('message', '')}", _LOG_LEVELS.get(kind, "info"),
                f"nbs-edge.{payload.get('stage', '')}", t_ns)


def _first_leaf(group: BaseExceptionGroup) -> BaseException:
    """The first exception in ``group`` that is not a cancellation (else the first one)."""
    leaves: list[BaseException] = []

    def walk(g: BaseExceptionGroup) -> None:
        for e in g.exceptions:
            walk(e) if isinstance(e, BaseExceptionGroup) else leaves.append(e)

    walk(group)
    return next((e for e in leaves if not isinstance(e, asyncio.CancelledError)), leaves[0])
