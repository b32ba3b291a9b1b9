"""Acquisition: a selection round, move, capture, pose check, priors, record, add.

A view is recorded durably (written and fsynced, in a worker thread) before it joins training.
H_train, the Fisher information of the training views, lives in the run's one
:class:`~nbs_edge.fisher.view_selector.ViewSelector` (``Acquisition.selector``).
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nbs_edge.errors import DeviceOperationError, PoseMismatchError
from nbs_edge.fisher.selection import Selection
from nbs_edge.fisher.view_selector import ViewSelector
from nbs_edge.hal.readings import ArmState, RgbdFrame
from nbs_edge.planning.candidates import CandidateGenerator, CandidatePose
from nbs_edge.planning.pool import CandidateSource
from nbs_edge.priors.pipeline import ViewPriors
from nbs_edge.priors.views import PriorView
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.budgets import hard_budget, soft_budget
from nbs_edge.supervisor.depth_supervision import note_empty_confidence
from nbs_edge.supervisor.events import Event
from nbs_edge.supervisor.policies import first_that_works, with_retries
from nbs_edge.supervisor.pose_check import checked_camera_pose
from nbs_edge.supervisor.session import record_view
from nbs_edge.supervisor.state import RunState
from nbs_edge.supervisor.views import process_frame, raster_camera, training_view
from nbs_edge.supervisor.visuals import RoundRecord, publish_round


@dataclass(frozen=True, eq=False)
class Acquired:
    """One captured view: the frame (at its checked pose), its TrainingView and priors."""

    frame: RgbdFrame
    view: TrainingView
    prior_view: PriorView
    priors: ViewPriors


@dataclass
class SelectionOutcome:
    candidates: list[CandidatePose]
    selection: Selection
    ranked: list[CandidatePose]


class Acquisition:
    """The acquisition stages of one run (candidates, motion, capture, priors, recording, selection)."""

    def __init__(self, run: RunState) -> None:
        self.run = run
        cfg = run.cfg
        self.candidates = CandidateSource(cfg, CandidateGenerator.from_config(cfg), seed=cfg.scene.seed,
                                          pool=run.rig.truth.candidate_pool())
        self.selector = ViewSelector(cfg.fisher, seed=cfg.scene.seed)
        self.T_tcp_camera = np.asarray(cfg.hand_eye.T_tcp_camera, dtype=np.float64)
        self.rounds: list[RoundRecord] = []  # this process's selection rounds (scores, the one taken), for the report

    # ------------------------------------------------------------------ one view

    async def move(self, cand: CandidatePose) -> ArmState:
        run, b = self.run, self.run.cfg.supervisor.budgets
        step0 = run.step()
        with run.stats.timed("move"):
            async with hard_budget("move", b.move_timeout_s, run.events):
                state = await run.rig.arm.move_to_pose(cand.T_base_tcp, timeout=b.move_timeout_s)
        cap = run.thread.max_steps if run.thread is not None else step0
        run.stats.move_windows.append((step0, run.step(), cap))
        if run.writer is not None:
            run.writer.write_arm_state(state, run.cfg.arm.id)
        return state

    async def capture(self, after_ns: int) -> RgbdFrame:
        run, b = self.run, self.run.cfg.supervisor.budgets

        async def attempt() -> RgbdFrame:
            async with hard_budget("capture", b.capture_timeout_s, run.events):
                while True:
                    frame = await run.rig.camera.read(timeout=b.capture_timeout_s)
                    if frame.provenance.t_host_ns >= after_ns:  # taken after the move ended
                        return frame

        with run.stats.timed("capture"):
            return await with_retries("capture", attempt, run.cfg.supervisor.capture_retries, run.events)

    def _posed(self, frame: RgbdFrame, state: ArmState, cand: CandidatePose) -> RgbdFrame:
        """The frame at its checked pose (PoseMismatchError, recorded as an event, when the check fails)."""
        run = self.run
        where = f"view {run.next_index} (frame {frame.provenance.seq})"
        try:
            T, figures = checked_camera_pose(frame.T_base_camera, state.T_base_tcp, self.T_tcp_camera,
                                             cand.T_base_tcp, run.cfg.supervisor.pose_check, where)
        except PoseMismatchError as exc:
            run.events.emit(Event("failure", "pose_check", str(exc), {
                "reported": None if frame.T_base_camera is None else frame.T_base_camera.tolist(),
                "expected": (state.T_base_tcp @ self.T_tcp_camera).tolist()}))
            raise
        run.stats.pose_errors.append(figures)
        return dataclasses.replace(frame, T_base_camera=T)

    async def acquire(self, cand: CandidatePose, first: bool, kind: str) -> Acquired:
        """Move, capture, check the pose, compute the priors (not yet recorded or trained on)."""
        run = self.run
        state = await self.move(cand)
        frame = self._posed(await self.capture(time.monotonic_ns()), state, cand)
        index = run.next_index
        run.next_index += 1
        assert run.pipeline is not None and run.writer is not None
        with run.stats.timed("priors"), \
                soft_budget("priors", run.cfg.supervisor.budgets.acquisition_budget_s, run.events):
            pv, priors = await asyncio.to_thread(process_frame, run.pipeline, frame, index, run.rig.truth, first,
                                                 run.cfg.camera.use_depth)
        run.writer.write_json("/priors/report", priors.summary(), frame.provenance.t_host_ns,
                              schema_name="nbs.PriorsReport")
        view = training_view(frame, priors, f"{kind}-{index:03d}")
        note_empty_confidence(view, run.cfg.train.losses, run.events)
        return Acquired(frame, view, pv, priors)

    async def record(self, got: Acquired, step: int, kind: str) -> None:
        """Record the view and fsync it, off the event loop: durable before it joins training."""
        run = self.run
        assert run.writer is not None
        with run.stats.timed("record"):
            await asyncio.to_thread(record_view, run.writer, got.frame, got.view, run.cfg.camera.id, step, kind)

    # ------------------------------------------------------------------ selection

    def select(self, model: Gaussians, views: Sequence[TrainingView], candidates: list[CandidatePose],
               sh_degree: int, budget_s: float) -> SelectionOutcome:
        """Score ``candidates`` (blocking; run it in a worker thread) within ``budget_s``."""
        camera = self.run.rig.camera.intrinsics
        with self.run.stats.timed("h_train"):
            self.selector.h_train(model, views, sh_degree)  # timed apart from the budgeted scoring
        sel = self.selector.select(model, views, [raster_camera(camera, c.T_base_camera) for c in candidates],
                                   sh_degree, budget_s)
        ranked = [candidates[i] for i in sel.ranked()]
        ranked += [c for i, c in enumerate(candidates) if i not in sel.ranked()]  # unscored ones after
        self.run.stats.decisions.append(time.perf_counter())
        return SelectionOutcome(candidates, sel, ranked)

    async def round(self, k: int) -> None:
        """Selection round ``k``: candidates, scores, the best one that works, recorded, then added."""
        run, cfg = self.run, self.run.cfg
        assert run.trainer is not None and run.thread is not None and run.writer is not None
        trainer, stats = run.trainer, run.stats
        t0, step0 = time.perf_counter(), run.thread.step
        state = await run.rig.arm.state()
        cands = await asyncio.to_thread(self.candidates.propose, state.joint_positions)
        if not cands:
            run.events.emit(Event("failure", "selection", "no feasible candidate pose; round skipped"))
            return
        snapshot, views, sh = await run.between_steps(
            lambda: (trainer.snapshot(), list(trainer.views), trainer.active_sh_degree()))
        budget = cfg.supervisor.budgets.selection_budget_s
        with soft_budget("selection", budget, run.events):
            outcome = await asyncio.to_thread(self.select, snapshot, views, cands, sh, budget)
        sel = outcome.selection
        stats.selection_s.append(sel.elapsed)
        stats.candidate_positions += [c.T_base_camera[:3, 3].tolist() for c in cands]
        run.writer.write_json("/selection", {
            "round": k, "step": run.thread.step, "strategy": sel.strategy, "scores": sel.scores,
            "n_scored": sel.n_scored, "elapsed_s": sel.elapsed, "estimate": sel.estimate, "best": sel.best,
            "errors": {str(i): e for i, e in sel.errors.items()},
            # share of each score from Gaussians no training view has seen (the 1/lambda term), and the
            # candidates it dominates (over half of the score)
            "unseen_share": [None if x != x else x for x in sel.unseen_share], "lambda_dominated": sel.lambda_dominated,
            "candidates": [c.T_base_camera.tolist() for c in cands]}, time.monotonic_ns(), schema_name="nbs.Selection")

        async def take(cand: CandidatePose) -> Acquired:
            return await self.acquire(cand, first=False, kind="nbv")

        try:
            used, got = await first_that_works("move", outcome.ranked, take, run.events)
        except DeviceOperationError as exc:
            run.events.emit(Event("failure", "acquisition", f"round {k} skipped: {exc}"))
            return
        self.candidates.mark_taken(outcome.ranked[used])
        publish_round(run, self.rounds, k, outcome, outcome.ranked[used], got.view)
        await self.record(got, run.thread.step, "nbv")
        view = got.view
        step_added = await run.between_steps(lambda: (trainer.add_view(view), trainer.step_count)[1])
        stats.view_steps.append(step_added)
        stats.chosen_positions.append(view.T_world_camera[:3, 3].tolist())
        t1 = time.perf_counter()
        stats.acquisition_windows.append((t0, t1, step0, run.thread.step))
        run.events.emit(Event("view_added", "acquisition", f"{view.name} at step {step_added}",
                              {"step": step_added, "seconds": t1 - t0, "selection_s": sel.elapsed}))
        if t1 - t0 > cfg.supervisor.budgets.acquisition_budget_s:
            run.events.emit(Event("overrun", "acquisition", f"took {t1 - t0:.2f} s",
                                  {"budget_s": cfg.supervisor.budgets.acquisition_budget_s, "actual_s": t1 - t0}))
        await run.checkpoint_async()
