"""What a viewer follows while the run trains: metrics on ``/metrics`` every ``recording.metrics_every``
steps, the splat on ``/splat`` (and the browser viewer) every ``recording.splat_every`` steps, and the
held-out PSNR on a few held-out views every ``supervisor.eval_every`` steps (``/metrics/heldout``).

A task on the event loop that looks at the training thread's step a few times a second; snapshots
are taken between steps, encoding, evaluation and writing run in a worker thread, so the training
thread only pays for the snapshot copy.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

import torch

from nbs_edge.recording import topics
from nbs_edge.splat.metrics import psnr
from nbs_edge.supervisor import visuals
from nbs_edge.supervisor.state import RunState
from nbs_edge.supervisor.training_thread import TrainingThread

log = logging.getLogger("nbs_edge.supervisor.monitor")
POLL_S = 0.25
HELDOUT_TOPIC = "/metrics/heldout"


def heldout_psnr(model: Any, views: list, sh_degree: int, backend: str) -> list[float]:
    """PSNR (dB) of the model's render at each view (colour only: the cheap metric)."""
    out = []
    with torch.no_grad():
        for v in views:
            r = model.render(v.raster_camera, sh_degree, extras=False, backend=backend)
            out.append(psnr(r.color[..., :3].clamp(0, 1), v.image))
    return out


class RunMonitor:
    """Publishes metrics, the splat and held-out PSNR during training (see the module docstring).

    ``viewer``: a :class:`~nbs_edge.recording.splat_viewer.SplatViewer` that gets the splat and the
    views whenever ``/splat`` does. ``psnr_history`` keeps (step, mean held-out PSNR) for the report.
    """

    def __init__(self, run: RunState, viewer: Any = None) -> None:
        self.run = run
        self.viewer = viewer
        self.psnr_history: list[tuple[int, float]] = []
        self._next = {"metrics": 0, "splat": 0, "eval": 0}
        self._views_shown = -1

    def _every(self, key: str) -> int:
        c = self.run.cfg
        return {"metrics": c.recording.metrics_every, "splat": c.recording.splat_every,
                "eval": c.supervisor.eval_every}[key]

    def _due(self, key: str, step: int) -> bool:
        every = self._every(key)
        if every <= 0 or step < self._next[key]:
            return False
        self._next[key] = (step // every + 1) * every
        return True

    async def run_while(self, thread: TrainingThread) -> None:
        """Until cancelled: publish whatever is due at the thread's current step."""
        for key in self._next:  # start at the next multiple (a resumed run does not repeat the past)
            every = self._every(key)
            self._next[key] = (thread.step // every + 1) * every if every > 0 else 0
        while True:
            await asyncio.sleep(POLL_S)
            try:
                await self.tick(thread)
            except asyncio.CancelledError:
                raise
            except Exception:  # noqa: BLE001 - what a viewer sees must never stop the run
                log.exception("monitor: publishing failed at step %d", thread.step)

    async def tick(self, thread: TrainingThread) -> None:
        step = thread.step
        if self._due("metrics", step) and thread.last_metrics is not None:
            await asyncio.to_thread(self.write_metrics, step, thread.last_metrics, thread.steps_per_s(10.0))
        splat, ev = self._due("splat", step), self._due("eval", step)
        if splat or ev:
            await self.publish(splat=splat, evaluate=ev)

    def write_metrics(self, step: int, result: Any, steps_per_s: float) -> None:
        w = self.run.writer
        if w is None or w.closed:
            return
        row = {"step": step, "loss": result.loss, "gaussians": result.num_gaussians, "steps_per_s": steps_per_s,
               "step_s": result.seconds, "views": len(self.run.trainer.views) if self.run.trainer else 0,
               **{f"loss_{k}": v for k, v in result.terms.items()}}
        w.write_json(topics.METRICS, row, schema_name="nbs.Metrics")

    async def publish(self, splat: bool = True, evaluate: bool = False) -> None:
        """Snapshot between steps; then (worker thread) the splat, the views and the held-out PSNR."""
        run = self.run
        if run.trainer is None:
            return
        trainer = run.trainer
        model, views, sh, step = await run.between_steps(
            lambda: (trainer.snapshot(), list(trainer.views), trainer.active_sh_degree(), trainer.step_count))
        heldout = (await asyncio.to_thread(run.heldout_views))[: run.cfg.supervisor.eval_views] if evaluate else []
        await asyncio.to_thread(self._publish, model, views, sh, step, splat, heldout)

    def _publish(self, model: Any, views: list, sh: int, step: int, splat: bool, heldout: list) -> None:
        w = self.run.writer
        if w is None or w.closed:
            return
        t = time.monotonic_ns()
        if splat:
            visuals.publish_splat(w, model, t)
            if len(views) != self._views_shown:
                visuals.publish_views(w, views, t)
            if self.viewer is not None:
                self.viewer.show_splat(visuals.splat_arrays(model))
                if len(views) != self._views_shown:
                    self.viewer.show_cameras(visuals.viewer_cameras(views))
            self._views_shown = len(views)
        if heldout:
            values = heldout_psnr(model, heldout, sh, self.run.trainer.backend if self.run.trainer else "auto")
            mean = sum(values) / len(values)
            if math.isfinite(mean):
                self.psnr_history.append((step, mean))
            w.write_json(HELDOUT_TOPIC, {"step": step, "psnr": mean, "views": len(values),
                                         "per_view": values}, schema_name="nbs.HeldoutMetrics")
