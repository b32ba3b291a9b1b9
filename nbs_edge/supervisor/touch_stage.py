"""The touch phase: after the vision phase, touches chosen by depth FisherRF refine the object.

A round (every ``supervisor.select_touch_every`` steps after the last view selection, ``touches_to_add``
of them) is

    selection   candidates on the object's surface (``touch.surface_source``: its Gaussians or the masks'
                visual hull, ``touch.hull``; touch.TouchPlanner: IK, box, table), scored by
                ``touch.strategy`` within ``supervisor.budgets.touch_selection_budget_s`` against H_train
                of every training view (``touch_cache``); the round's scores go to ``/touches``
    touch       down the ranking, at most ``touch.max_attempts`` candidates: a joint move to the clearance
                pose that keeps the gel off the object (``touch.transfer``), then the guarded touch
                (standoff, approach until contact, press, capture, retract) within
                ``budgets.touch_timeout_s``; no such move, no contact, contact on a joint move, a refused
                plan or an unreachable pose -> an event and the next candidate
    measure     radial depth -> points -> mesh -> touch-camera depth (``touch.measure_touch``)
    record      the touch, fsynced (``session.record_touch``), before it joins training
    add         the depth-only touch view and Gaussians at the contact (``touch.supervision``)

Failures: a NaN or negative radial depth (DataError) skips the touch (an event, the round ends); a
tactile sensor that goes silent (the guarded touch has stopped the arm within ``touch.sensor_timeout_s``)
follows ``supervisor.touch_failure``: ``end_touches`` (an event; the rest of the touch phase is skipped,
the run finishes) or ``abort`` (CriticalFailure); an arm fault is a CriticalFailure. Training keeps
running during every motion: the training thread is held only at the next selection step.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import ArmFaultError, ConfigError, DataError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.fisher.h_train_cache import HTrainCache
from nbs_edge.hal.rig import Rig
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.budgets import hard_budget, soft_budget
from nbs_edge.supervisor.events import Event
from nbs_edge.supervisor.finish import evaluate_heldout
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.session import TouchToRecord, record_touch
from nbs_edge.supervisor.state import RunState
from nbs_edge.touch.candidates import TouchCandidate, TouchPlanner
from nbs_edge.touch.depth_model import TactileDepth, make_tactile_depth
from nbs_edge.touch.guarded import GuardedTouch, TactileSilentError, TouchOutcome, TouchPlan
from nbs_edge.touch.hull import surface_source, touch_surface
from nbs_edge.touch.measure import TouchMeasurement, measure_touch
from nbs_edge.touch.selection import FisherTouchStrategy, TouchSelection, make_touch_strategy
from nbs_edge.touch.supervision import contact_gaussians, contact_seeds, touch_view
from nbs_edge.touch.transfer import plan_transfer

STAGE = "touch"


def touch_schedule(cfg: NbsConfig) -> list[int]:
    """Training steps of the touch rounds: every ``select_touch_every`` after the last view selection."""
    sup, total = cfg.supervisor, cfg.train.steps
    base = sup.select_every * sup.views_to_add
    return [min(total - 1, base + sup.select_touch_every * (j + 1)) for j in range(sup.touches_to_add)]


def touch_depth_model(cfg: NbsConfig, rig: Rig) -> TactileDepth:
    """The tactile depth model of the run, resolved before anything moves: the configured ONNX file, else the
    twin's simulated network (``rig.truth.tactile_depth``); ConfigError without a tactile sensor, or for a
    real sensor without ``tactile.depth_model_path``."""
    if rig.tactile is None:
        raise ConfigError(f"supervisor.touches_to_add = {cfg.supervisor.touches_to_add} needs a tactile sensor; "
                          "tactile.type is 'none'")
    return make_tactile_depth(cfg.tactile, simulated=rig.truth.tactile_depth(rig.tactile))


@dataclass
class TouchChoice:
    """A selection round's candidates, scores and the order they are tried in."""

    candidates: list[TouchCandidate]
    selection: TouchSelection
    order: list[int]  # ranked scored candidates, then the unscored ones
    obstacles: np.ndarray  # [N, 3] the object's surface points in the model (joint moves keep the gel off them)


class TouchStage:
    """The touch rounds of one run (module docstring)."""

    def __init__(self, run: RunState, kinematics: Any, depth: TactileDepth) -> None:
        cfg = run.cfg
        self.run = run
        self.depth = depth
        self.planner = TouchPlanner.from_config(cfg, kinematics)
        self.strategy = make_touch_strategy(cfg.touch, cfg.fisher, seed=cfg.scene.seed)
        # touch Gaussians have no ancestor: they start unseen by the older views (their own touch view covers them)
        self.cache = (HTrainCache(self.strategy.hessian, orphans="zero")
                      if isinstance(self.strategy, FisherTouchStrategy) else None)
        self.rng = np.random.default_rng([cfg.scene.seed, 0x70C4])
        self.T_tcp_tactile = np.asarray(cfg.hand_eye.T_tcp_tactile, dtype=np.float64)
        self.ended: str | None = None  # why the touch phase ended early (touch_failure = end_touches)
        self.surface_source: str | None = None  # where candidates come from ("model" or "hull"; touch.hull)

    # ------------------------------------------------------------------ selection

    def candidates(self, model: Gaussians, q_current: np.ndarray, views: Sequence[TrainingView] = ()
                   ) -> tuple[list[TouchCandidate], np.ndarray]:
        """Reachable candidates on the object surface (``touch.surface_source``: the model's Gaussians or the
        views' visual hull, ``touch.hull``), and its points [N, 3] (blocking: IK)."""
        cfg = self.run.cfg
        table_z = cfg.planning.table_height_m
        if self.surface_source is None:  # resolved on the first round's (vision-phase) model, then kept
            self.surface_source = surface_source(model, views, cfg.touch, table_z)
        surface = touch_surface(model, views, cfg.touch, np.asarray(cfg.scene.object_center), table_z,
                                self.surface_source)
        return self.planner.generate(surface, rng=self.rng, q_current=q_current), surface.points

    def select(self, cands: list[TouchCandidate], obstacles: np.ndarray, model: Gaussians,
               views: Sequence[TrainingView], sh_degree: int, budget_s: float) -> TouchChoice:
        """The candidates' scores within ``budget_s`` (blocking; H_train first, timed apart as ``h_train``)."""
        h_train = None
        if self.cache is not None and cands:
            with self.run.stats.timed("touch_h_train"):
                h_train = self.cache.get(model, views, sh_degree)
        sel = self.strategy.select(cands, model, h_train, budget_s)
        ranked = sel.ranked()
        order = ranked + [i for i in range(len(cands)) if i not in ranked and self.strategy.name != "none"]
        return TouchChoice(cands, sel, order, obstacles)

    def _record_selection(self, k: int, choice: TouchChoice) -> None:
        run, sel = self.run, choice.selection
        assert run.writer is not None
        run.writer.write_json("/touches", {
            "round": k, "step": run.step(), "strategy": sel.strategy, "scores": sel.scores, "n_scored": sel.n_scored,
            "elapsed_s": sel.elapsed, "estimate": sel.estimate, "best": sel.best, "order": choice.order,
            "errors": {str(i): e for i, e in sel.errors.items()}, "pullback_m": sel.pullback_m,
            "surface_source": self.surface_source,
            "candidates": [{"gaussian": c.gaussian, "point": c.point.tolist(), "normal": c.normal.tolist(),
                            "T_base_sensor": c.T_base_sensor.tolist()} for c in choice.candidates]},
            time.monotonic_ns(), schema_name="nbs.TouchSelection")

    # ------------------------------------------------------------------ one round

    async def round(self, k: int) -> None:
        """Touch round ``k`` (module docstring)."""
        run, cfg = self.run, self.run.cfg
        b = cfg.supervisor.budgets
        if self.ended is not None:
            run.events.emit(Event("skipped", STAGE, f"touch round {k} skipped: {self.ended}"))
            return
        trainer = run.trainer
        assert trainer is not None and run.writer is not None
        t0 = time.perf_counter()
        state = await run.rig.arm.state()
        snapshot, views, sh = await run.between_steps(
            lambda: (trainer.snapshot(), list(trainer.views), trainer.active_sh_degree()))
        if run.pre_touch_model is None:
            run.pre_touch_model = snapshot
            run.stats.pre_touch_eval = await evaluate_heldout(run)
        with run.stats.timed("touch_candidates"):
            cands, obstacles = await asyncio.to_thread(self.candidates, snapshot, state.joint_positions, views)
        with soft_budget("touch_selection", b.touch_selection_budget_s, run.events):
            choice = await asyncio.to_thread(self.select, cands, obstacles, snapshot, views, sh,
                                             b.touch_selection_budget_s)
        run.stats.touch_selection_s.append(choice.selection.elapsed)
        self._record_selection(k, choice)
        if not choice.order:
            why = "no reachable candidate" if not choice.candidates else f"strategy {choice.selection.strategy}"
            run.events.emit(Event("failure" if not choice.candidates else "skipped", STAGE,
                                  f"touch round {k}: no touch ({why})"))
            return
        await self._touch_down_the_ranking(k, choice, snapshot)
        if time.perf_counter() - t0 > b.touch_round_budget_s:
            run.events.emit(Event("overrun", "touch_round", f"round {k} took {time.perf_counter() - t0:.2f} s",
                                  {"budget_s": b.touch_round_budget_s, "actual_s": time.perf_counter() - t0}))

    async def _touch_down_the_ranking(self, k: int, choice: TouchChoice, snapshot: Gaussians) -> None:
        run, cfg = self.run, self.run.cfg
        for rank, i in enumerate(choice.order[: cfg.touch.max_attempts]):
            cand = choice.candidates[i]
            plan = await self._plan(cand, choice.obstacles)
            if plan is None:
                run.events.emit(Event("fallback", STAGE, f"candidate {i}: no joint move to its clearance pose keeps "
                                      "the gel off the object", {"round": k, "candidate": i}))
                continue
            try:
                out = await self._guarded(plan)
            except ArmFaultError as exc:
                raise CriticalFailure(f"touch: arm fault: {exc}") from exc
            except TactileSilentError as exc:
                self._sensor_failed(k, exc)
                return
            except DataError as exc:
                run.events.emit(Event("failure", STAGE, f"touch round {k} skipped: {exc}",
                                      {"round": k, "candidate": i}))
                return
            except DeviceTimeoutError as exc:  # the touch ran past its budget: the arm was stopped
                await run.rig.arm.stop()
                run.events.emit(Event("failure", STAGE, f"touch round {k} skipped: {exc}", {"round": k, "candidate": i}))
                return
            except DeviceOperationError as exc:  # refused before sending, unreachable, halted
                run.events.emit(Event("fallback", STAGE, f"candidate {i} failed: {exc}", {"round": k, "candidate": i}))
                continue
            if out.status != "contact":
                run.events.emit(Event("fallback", STAGE, f"candidate {i}: {out.status}: {'; '.join(out.events)}",
                                      {"round": k, "candidate": i, "status": out.status}))
                continue
            try:
                m = await asyncio.to_thread(self._measure, out)
            except DataError as exc:
                run.events.emit(Event("failure", STAGE, f"touch round {k} skipped: {exc}", {"round": k, "candidate": i}))
                return
            if not m.in_contact:
                run.events.emit(Event("fallback", STAGE, f"candidate {i}: the touch camera saw no contact surface",
                                      {"round": k, "candidate": i}))
                continue
            await self._add(k, i, rank, choice, out, m, snapshot)
            return
        run.events.emit(Event("failure", STAGE, f"touch round {k}: no candidate gave a touch", {"round": k}))

    async def _plan(self, cand: TouchCandidate, obstacles: np.ndarray) -> TouchPlan | None:
        """The candidate's plan from where the arm is now, through a via pose when the direct joint move would
        sweep the gel through the object (touch.transfer); None when no such move is found."""
        cfg = self.run.cfg
        if cand.q_clearance is None:
            return TouchPlan.from_candidate(cand, cfg.touch)
        q_now = (await self.run.rig.arm.state()).joint_positions
        via = await asyncio.to_thread(plan_transfer, self.planner.kin, cfg.planning, cfg.touch, q_now,
                                      cand.q_clearance, self.T_tcp_tactile, obstacles)
        return None if via is None else TouchPlan.from_candidate(cand, cfg.touch, tuple(via))

    async def _guarded(self, plan: TouchPlan) -> TouchOutcome:
        """One guarded touch under its hard budget; the training steps it overlapped go to touch_windows."""
        run, cfg = self.run, self.run.cfg
        a = cfg.arm
        guard = GuardedTouch(run.rig.arm, run.rig.tactile, self.depth, cfg.touch, a.workspace,
                             a.max_cartesian_speed_m_s, cfg.supervisor.budgets.move_timeout_s, self.T_tcp_tactile)
        step0 = run.step()
        try:
            with run.stats.timed("touch"):
                async with hard_budget("touch", cfg.supervisor.budgets.touch_timeout_s, run.events):
                    return await guard.run(plan)
        finally:
            cap = run.thread.max_steps if run.thread is not None else step0
            run.stats.touch_windows.append((step0, run.step(), cap))
            if run.writer is not None and run.rig.arm.connected:
                run.writer.write_arm_state(await run.rig.arm.state(), cfg.arm.id)

    def _measure(self, out: TouchOutcome) -> TouchMeasurement:
        assert out.frame is not None and out.radial_depth is not None and out.T_base_tcp is not None
        cfg = self.run.cfg
        return measure_touch(out.radial_depth, out.reference_depth, out.frame.camera, out.T_base_tcp @ self.T_tcp_tactile,
                             cfg.touch, cfg.tactile.id)

    def _sensor_failed(self, k: int, exc: Exception) -> None:
        run = self.run
        if run.cfg.supervisor.touch_failure == "abort":
            run.events.emit(Event("failure", STAGE, f"touch round {k}: {exc}; aborting (supervisor.touch_failure)"))
            raise CriticalFailure(f"touch: {exc}") from exc
        self.ended = f"the tactile sensor failed in round {k}: {exc}"
        run.events.emit(Event("failure", STAGE, f"touch round {k}: {exc}; touch phase ended "
                              "(supervisor.touch_failure = end_touches)", {"round": k}))

    async def _add(self, k: int, i: int, rank: int, choice: TouchChoice, out: TouchOutcome, m: TouchMeasurement,
                   snapshot: Gaussians) -> None:
        """Record the touch durably, then add its view and its contact Gaussians between two steps."""
        run, cfg = self.run, self.run.cfg
        trainer = run.trainer
        assert trainer is not None and run.writer is not None and out.frame is not None
        name = f"touch-{run.next_touch:03d}"
        run.next_touch += 1
        seeds = contact_seeds(m)
        view = touch_view(m, name, cfg.train.losses.touch_sigma_px)
        gaussians = contact_gaussians(seeds, snapshot, cfg.touch)
        info = {"round": k, "candidate": i, "rank": rank, "strategy": choice.selection.strategy,
                "score": choice.selection.scores[i], "T_base_sensor": m.T_base_sensor.tolist(),
                "T_base_tcp": out.T_base_tcp.tolist(), "deformation_m": out.deformation_m, "travel_m": out.travel_m,
                "gaussians_added": len(gaussians)}
        touch = TouchToRecord(out.frame, out.radial_depth, out.reference_depth, view, seeds, info)
        with run.stats.timed("record"):
            await asyncio.to_thread(record_touch, run.writer, cfg.tactile.id, touch, run.step())

        def add() -> int:
            trainer.add_view(view)
            trainer.add_gaussians(gaussians.means, gaussians.scales, gaussians.quats, gaussians.opacities,
                                  gaussians.colors, gaussians.extras)
            return trainer.step_count

        step_added = await run.between_steps(add)
        stats = run.stats
        stats.touch_steps.append(step_added)
        stats.touch_points.append(seeds.points.mean(axis=0).tolist())
        stats.touch_normals.append((-m.T_base_sensor[:3, 2]).tolist())
        run.events.emit(Event("touch_added", STAGE, f"{name} at step {step_added} (candidate {i}, rank {rank})",
                              {"step": step_added, "round": k, "candidate": i, "gaussians": len(gaussians),
                               "valid_px": int(m.valid.sum())}))
        await run.checkpoint_async()
