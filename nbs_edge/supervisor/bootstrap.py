"""Bootstrap: the initial views, lifting them into the first Gaussians, or restoring a killed run.

Resume works from any point: state.json exists from the first recorded view on. Killed during the
initial views, a run resumes with the views it recorded and captures the rest; killed later, it
loads the last checkpoint (or the previous one, when the last is damaged) and adds every view
recorded after it. A restore that fails changes no file.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nbs_edge.errors import ArmFaultError, DataError, DeviceOperationError
from nbs_edge.priors.lifting import lift_views
from nbs_edge.priors.views import PriorView
from nbs_edge.splat.checkpoint import read_checkpoint
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.acquisition import Acquisition
from nbs_edge.supervisor.events import Event
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.session import (
    RecordedTouch,
    RecordedView,
    read_state,
    recorded_touches,
    recorded_views,
)
from nbs_edge.supervisor.state import RunState
from nbs_edge.touch.supervision import contact_gaussians


@dataclass(frozen=True, eq=False)
class LiftInput:
    """What lifting needs of one initial view."""

    view: TrainingView
    prior_view: PriorView
    depth: np.ndarray  # [H, W] per-mask aligned depth
    object_mask: np.ndarray | None  # [H, W] bool


async def initial_views(run: RunState, acq: Acquisition, have: list[LiftInput] | None = None) -> None:
    """Capture views at feasible poses until ``supervisor.initial_views`` are recorded (``have`` are
    recorded already), recording each and the session state; then lift and start the trainer."""
    cfg = run.cfg
    n = cfg.supervisor.initial_views
    got: list[LiftInput] = list(have or [])
    state = await run.rig.arm.state()
    cands = await asyncio.to_thread(acq.candidates.propose, state.joint_positions, 3 * (n - len(got)))
    if len(cands) < n - len(got):
        raise CriticalFailure(f"initial views: only {len(cands)} of {n - len(got)} feasible poses found")
    first = True
    for cand in cands:
        if len(got) >= n:
            break
        try:
            a = await acq.acquire(cand, first=first, kind="init")
        except DeviceOperationError as exc:
            if isinstance(exc, ArmFaultError):
                raise
            run.events.emit(Event("fallback", "initial_views", f"pose skipped: {exc}"))
            continue
        first = False
        acq.candidates.mark_taken(cand)
        await acq.record(a, 0, "initial")
        got.append(LiftInput(a.view, a.prior_view, a.priors.depth, a.priors.object_mask))
        run.stats.initial_positions.append(a.view.T_world_camera[:3, 3].tolist())
        await asyncio.to_thread(run.save_state, [g.view.name for g in got], "initial_views")
    if len(got) < n:
        raise CriticalFailure(f"initial views: captured {len(got)} of {n}")
    lifted = await asyncio.to_thread(lift_views, [g.prior_view for g in got], [g.depth for g in got],
                                     cfg.priors.lifting, [g.object_mask for g in got], cfg.scene.seed)
    t = lifted.as_tensors()
    extras = torch.where(t["is_object"], 2.0, -2.0).reshape(-1, 1).float()
    model = Gaussians.create(t["means"], t["scales"], t["quats"], t["opacities"], t["colors"], extras,
                             sh_degree=cfg.splat.sh_degree, extra_channels=1)
    run.trainer = Trainer(model, [g.view for g in got], cfg.train, cfg.splat, seed=cfg.scene.seed)
    run.events.emit(Event("initialised", "lifting", f"{len(lifted)} Gaussians from {len(got)} views",
                          {"gaussians": len(lifted), "views": len(got)}))
    await asyncio.to_thread(run.checkpoint)


def _lift_input(rec: RecordedView) -> LiftInput:
    """A recorded initial view as lifting input (the recorded frame colour is the uint8 image exactly)."""
    v = rec.view
    rgb = np.clip(np.rint(v.image.numpy() * 255.0), 0, 255).astype(np.uint8)
    depth = v.depth.numpy() if v.depth is not None else np.zeros(rgb.shape[:2], np.float32)
    mask = v.object_mask.numpy() > 0.5 if v.object_mask is not None else None
    return LiftInput(v, PriorView(rgb, depth, v.camera, v.T_world_camera, v.name), depth, mask)


def _recorded(run: RunState) -> list[RecordedView]:
    """Every view in the session's earlier recordings, in order (an unreadable file is an event, not a stop)."""
    out: list[RecordedView] = []
    for path in run.paths.recordings():
        try:
            out += recorded_views(path, run.cfg.camera.id)
        except DataError as exc:
            run.events.emit(Event("fallback", "resume", f"{path.name}: unreadable, its views skipped: {exc}"))
    return out


def _load_trainer(run: RunState) -> tuple[Trainer, dict, Path] | None:
    """The trainer from last.pt, else prev.pt (with an event saying why); None when neither exists."""
    cfg = run.cfg
    errors = []
    for path in (run.paths.checkpoint, run.paths.previous_checkpoint):
        if not path.is_file():
            continue
        trainer = Trainer(Gaussians.empty(cfg.splat.sh_degree, 1), [], cfg.train, cfg.splat, seed=cfg.scene.seed)
        try:
            state = read_checkpoint(path)
            trainer.load_state_dict(state)
        except DataError as exc:
            errors.append(str(exc))
            run.events.emit(Event("fallback", "resume", f"{path.name} is damaged ({exc}); trying the previous one"))
            continue
        if errors:
            run.events.emit(Event("resumed", "checkpoint", f"resumed from {path.name}: {'; '.join(errors)}"))
        return trainer, dict(state.get("run", {})), path
    if errors:
        raise CriticalFailure(f"{run.paths.root}: no usable checkpoint ({'; '.join(errors)}); files left as they were")
    return None


def _recorded_touches(run: RunState) -> list[RecordedTouch]:
    """Every touch in the session's earlier recordings, in order (none unless the run makes touches)."""
    cfg = run.cfg
    if not cfg.supervisor.touches_to_add:
        return []
    out: list[RecordedTouch] = []
    for path in run.paths.recordings():
        try:
            out += recorded_touches(path, cfg.tactile.id, cfg.train.losses.touch_sigma_px)
        except DataError as exc:
            run.events.emit(Event("fallback", "resume", f"{path.name}: unreadable, its touches skipped: {exc}"))
    return out


@dataclass(frozen=True, eq=False)
class ResumePlan:
    """What a resume found, read before this run opens its own recording (so a failed one writes nothing)."""

    state: dict
    loaded: tuple[Trainer, dict, Path] | None  # (trainer, schedule, checkpoint file), None: no checkpoint yet
    recorded: list[RecordedView]
    touches: list[RecordedTouch] = field(default_factory=list)


def plan_resume(run: RunState) -> ResumePlan:
    """Read state.json, the checkpoint (falling back to prev.pt), every recorded view and touch (blocking)."""
    state = read_state(run.paths)
    return ResumePlan(state, _load_trainer(run), _recorded(run), _recorded_touches(run))


def _restore_touches(run: RunState, trainer: Trainer, plan: ResumePlan, schedule: dict) -> int:
    """Touches recorded after the checkpoint join again (view and contact Gaussians); returns how many."""
    have = {v.name for v in trainer.views}
    touch_steps = list(schedule.get("touch_steps", plan.state.get("touch_steps", [])))
    recovered = 0
    for t in plan.touches:
        if t.view.name not in have:
            g = contact_gaussians(t.seeds, trainer.model, run.cfg.touch)
            trainer.add_view(t.view)
            trainer.add_gaussians(g.means, g.scales, g.quats, g.opacities, g.colors, g.extras)
            have.add(t.view.name)
            touch_steps.append(max(t.step, trainer.step_count))
            recovered += 1
        run.stats.touch_points.append(t.seeds.points.mean(axis=0).tolist())
        run.stats.touch_normals.append((-np.asarray(t.info["T_base_sensor"])[:3, 2]).tolist())
    run.stats.touch_steps = touch_steps
    run.next_touch = max(int(schedule.get("next_touch", plan.state.get("next_touch", 0))),
                         sum(1 for v in trainer.views if v.depth_only))
    return recovered


async def restore(run: RunState, acq: Acquisition, plan: ResumePlan) -> None:
    """Resume: the checkpoint and every view recorded after it, or the initial views recorded so far."""
    cfg, state = run.cfg, plan.state
    if plan.loaded is None:  # killed during the initial views: keep those recorded, capture the rest
        have = [_lift_input(r) for r in plan.recorded if r.kind == "initial"][: cfg.supervisor.initial_views]
        run.next_index = max(int(state.get("next_index", 0)), len(have))
        run.stats.initial_positions = [h.view.T_world_camera[:3, 3].tolist() for h in have]
        run.events.emit(Event("resumed", "initial_views", f"{len(have)} of {cfg.supervisor.initial_views} initial "
                              "views recorded; capturing the rest", {"recovered_views": len(have)}))
        await initial_views(run, acq, have)
        return
    trainer, schedule, _path = plan.loaded
    have = {v.name for v in trainer.views}
    view_steps = list(schedule.get("view_steps", state.get("view_steps", [])))
    recovered = 0
    for r in plan.recorded:
        if r.view.name not in have:
            trainer.add_view(r.view)
            have.add(r.view.name)
            recovered += 1
            if r.kind == "nbv":
                view_steps.append(max(r.step, trainer.step_count))
    recovered_touches = _restore_touches(run, trainer, plan, schedule)
    run.trainer = trainer
    run.stats.view_steps = view_steps
    run.next_index = max(int(schedule.get("next_index", state.get("next_index", 0))),
                         sum(1 for v in trainer.views if not v.depth_only))
    for v in (v for v in trainer.views if not v.depth_only):
        (run.stats.initial_positions if v.name.startswith("init") else run.stats.chosen_positions).append(
            v.T_world_camera[:3, 3].tolist())
    run.events.emit(Event("resumed", "session", f"step {trainer.step_count}, {len(trainer.views)} views "
                          f"({recovered} recovered from the recording, {recovered_touches} touches)",
                          {"step": trainer.step_count, "recovered_views": recovered,
                           "recovered_touches": recovered_touches}))
