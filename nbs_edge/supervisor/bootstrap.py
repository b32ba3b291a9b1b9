"""Bootstrap: the initial views, lifting them into the first Gaussians, or restoring a killed run."""

from __future__ import annotations

import asyncio

import torch

from nbs_edge.errors import ArmFaultError, DeviceOperationError
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.supervisor.acquisition import Acquired, Acquisition
from nbs_edge.supervisor.events import Event
from nbs_edge.supervisor.policies import CriticalFailure
from nbs_edge.supervisor.session import read_state, recorded_views
from nbs_edge.supervisor.state import RunState


async def initial_views(run: RunState, acq: Acquisition) -> None:
    """Capture ``supervisor.initial_views`` views at feasible poses, record each, lift, start the trainer."""
    cfg = run.cfg
    n = cfg.supervisor.initial_views
    state = await run.rig.arm.state()
    cands = await asyncio.to_thread(acq.candidates.propose, state.joint_positions, 3 * n)
    if len(cands) < n:
        raise CriticalFailure(f"initial views: only {len(cands)} of {n} feasible poses found")
    got: list[Acquired] = []
    for cand in cands:
        if len(got) >= n:
            break
        try:
            view = await acq.acquire(cand, first=not got, kind="init")
        except DeviceOperationError as exc:
            if isinstance(exc, ArmFaultError):
                raise
            run.events.emit(Event("fallback", "initial_views", f"pose skipped: {exc}"))
            continue
        acq.candidates.mark_taken(cand)
        await acq.record(view, 0, "initial")
        got.append(view)
        run.stats.initial_positions.append(view.view.T_world_camera[:3, 3].tolist())
    if len(got) < n:
        raise CriticalFailure(f"initial views: captured {len(got)} of {n}")
    assert run.pipeline is not None
    lifted = await asyncio.to_thread(run.pipeline.lift, [g.prior_view for g in got], [g.priors for g in got],
                                     cfg.scene.seed)
    t = lifted.as_tensors()
    extras = torch.where(t["is_object"], 2.0, -2.0).reshape(-1, 1).float()
    model = Gaussians.create(t["means"], t["scales"], t["quats"], t["opacities"], t["colors"], extras,
                             sh_degree=cfg.splat.sh_degree, extra_channels=1)
    run.trainer = Trainer(model, [g.view for g in got], cfg.train, cfg.splat, seed=cfg.scene.seed)
    run.events.emit(Event("initialised", "lifting", f"{len(lifted)} Gaussians from {len(got)} views",
                          {"gaussians": len(lifted), "views": len(got)}))
    await asyncio.to_thread(run.checkpoint)


async def restore(run: RunState) -> None:
    """Resume: the checkpoint, then every recorded view the checkpoint does not hold."""
    cfg = run.cfg
    state = read_state(run.paths)
    if not run.paths.checkpoint.is_file():
        raise CriticalFailure(f"{run.paths.root}: no checkpoint to resume from")
    trainer = Trainer(Gaussians.empty(cfg.splat.sh_degree, 1), [], cfg.train, cfg.splat, seed=cfg.scene.seed)
    await asyncio.to_thread(trainer.load_checkpoint, run.paths.checkpoint)
    have = {v.name for v in trainer.views}
    recovered = 0
    for path in run.paths.recordings()[:-1]:  # the last one is the file this run just opened
        for view in await asyncio.to_thread(recorded_views, path, cfg.camera.id):
            if view.name not in have:
                trainer.add_view(view)
                have.add(view.name)
                recovered += 1
    run.trainer = trainer
    run.stats.view_steps = list(state.get("view_steps", []))
    run.next_index = max(int(state.get("next_index", 0)), len(trainer.views))
    for v in trainer.views:
        (run.stats.initial_positions if v.name.startswith("init") else run.stats.chosen_positions).append(
            v.T_world_camera[:3, 3].tolist())
    run.events.emit(Event("resumed", "session", f"step {trainer.step_count}, {len(trainer.views)} views "
                          f"({recovered} recovered from the recording)",
                          {"step": trainer.step_count, "recovered_views": recovered}))
