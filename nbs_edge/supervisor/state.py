"""The state of one run that the supervisor's stages share: config, rig, session, trainer, figures."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from nbs_edge.config import NbsConfig
from nbs_edge.hal.rig import Rig
from nbs_edge.priors.pipeline import PriorPipeline
from nbs_edge.recording import SessionWriter
from nbs_edge.splat.checkpoint import write_checkpoint
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.events import EventLog
from nbs_edge.supervisor.session import SessionPaths, write_state
from nbs_edge.supervisor.training_thread import TrainingThread

T = TypeVar("T")


@dataclass
class RunStats:
    """Figures of one run (also in metrics.json)."""

    view_steps: list[int] = field(default_factory=list)  # training step at which each view was added
    # (step at move start, step at move end, the training thread's step cap during the move)
    move_windows: list[tuple[int, int, int]] = field(default_factory=list)
    acquisition_windows: list[tuple[float, float, int, int]] = field(default_factory=list)  # t0, t1, step0, step1
    selection_s: list[float] = field(default_factory=list)
    decisions: list[float] = field(default_factory=list)  # perf_counter when each selection returned
    history: list[dict[str, float]] = field(default_factory=list)
    step_ends: list[tuple[float, int, int]] = field(default_factory=list)  # (perf_counter, step, gaussians)
    stage_s: dict[str, list[float]] = field(default_factory=dict)  # seconds of each call of a stage
    initial_positions: list[list[float]] = field(default_factory=list)
    chosen_positions: list[list[float]] = field(default_factory=list)
    candidate_positions: list[list[float]] = field(default_factory=list)
    pose_errors: list[dict[str, float]] = field(default_factory=list)  # the pose check's figures per view
    initial_eval: dict[str, Any] | None = None
    # the touch phase (touch_stage.py)
    touch_steps: list[int] = field(default_factory=list)  # training step at which each touch was added
    touch_windows: list[tuple[int, int, int]] = field(default_factory=list)  # per guarded touch, as move_windows
    touch_points: list[list[float]] = field(default_factory=list)  # contact centre of each added touch (base)
    touch_normals: list[list[float]] = field(default_factory=list)  # its outward normal (against the approach)
    touch_selection_s: list[float] = field(default_factory=list)
    pre_touch_eval: dict[str, Any] | None = None

    @contextlib.contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        """Append the block's wall time to ``stage_s[stage]``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.stage_s.setdefault(stage, []).append(time.perf_counter() - t0)


class RunState:
    """What the stages of one run share; the supervisor creates it once the rig is built."""

    def __init__(self, cfg: NbsConfig, paths: SessionPaths, rig: Rig, events: EventLog,
                 config_source: Path | None = None) -> None:
        self.cfg = cfg
        self.config_source = config_source  # the user's config file (resume reads the arm's credentials there)
        self.paths = paths
        self.rig = rig
        self.events = events
        self.stats = RunStats()
        self.writer: SessionWriter | None = None
        self.pipeline: PriorPipeline | None = None
        self.trainer: Trainer | None = None
        self.thread: TrainingThread | None = None
        self.next_index = 0  # number of the next captured view (names: init-000, nbv-006, ...)
        self.next_touch = 0  # number of the next touch (names: touch-000, ...)
        self.pre_touch_model: Gaussians | None = None  # the model when the touch phase began (report figures)
        self.finished = False
        self._heldout: list[TrainingView] | None = None

    # ------------------------------------------------------------------ training

    def step(self) -> int:
        if self.thread is not None:
            return self.thread.step
        return self.trainer.step_count if self.trainer is not None else 0

    async def between_steps(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` between two training steps (or in a worker thread when training is not running)."""
        if self.thread is not None and self.thread.alive:
            return await self.thread.call_between_steps(fn)
        return await asyncio.to_thread(fn)

    # ------------------------------------------------------------------ durable state

    def schedule(self) -> dict[str, Any]:
        """What resume needs besides the model: the selection schedule so far and the view numbering."""
        return {"view_steps": list(self.stats.view_steps), "next_index": self.next_index, "finished": self.finished,
                "touch_steps": list(self.stats.touch_steps), "next_touch": self.next_touch}

    def save_state(self, views: list[str] | None = None, phase: str = "training") -> None:
        """Rewrite state.json atomically: step, views, schedule, finished flag, phase, the config file."""
        step = self.trainer.step_count if self.trainer is not None else 0
        names = views if views is not None else [v.name for v in self.trainer.views] if self.trainer else []
        write_state(self.paths, {"step": step, "views": names, **self.schedule(), "phase": phase,
                                 "config_path": str(self.config_source) if self.config_source else None})

    def checkpoint(self) -> None:
        """Checkpoint (with the schedule, the previous one kept as prev.pt) and state.json; blocking,
        between steps or with training stopped. A full disk raises StorageFullError, files untouched."""
        if self.trainer is None:
            return
        write_checkpoint({**self.trainer.state_dict(), "run": self.schedule()}, self.paths.checkpoint,
                         keep_previous=self.paths.previous_checkpoint)
        self.save_state()

    async def checkpoint_async(self) -> None:
        if self.trainer is not None:
            await self.between_steps(self.checkpoint)

    # ------------------------------------------------------------------ evaluation views

    def heldout_views(self) -> list[TrainingView]:
        """The rig's held-out views as TrainingViews (empty on a real rig); built once."""
        if self._heldout is None:
            hv = self.rig.truth.heldout_views(self.cfg.supervisor.heldout_views, seed=self.cfg.scene.seed)
            self._heldout = [TrainingView(h.color, h.camera, h.T_world_camera, depth=h.depth,
                                          object_mask=h.object_mask.astype("float32"), name=h.name) for h in hv]
        return self._heldout
