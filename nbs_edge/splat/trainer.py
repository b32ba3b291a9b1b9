"""The training loop: one view per step, the NBS loss set, densification, camera optimisation.

``Trainer.step()`` is safe to call from a worker thread while other threads ``add_view`` /
``add_gaussians`` / ``snapshot`` (one re-entrant lock). A step that meets bad data (non-finite
loss or gradient, a render error) raises ``DataError`` and leaves parameters, optimizer moments,
densification statistics, RNG and step count exactly as they were. A depth-only touch view gets its
weighted depth L1 only (``splat.touch_loss``) and no camera correction; it densifies like any other.

Threads: the trainer sets no process-wide thread count (entry points do, ``splat.threads``); its own
kernel calls run with ``SplatConfig.raster_threads`` (``kernel.scoped_threads``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.errors import DataError
from nbs_edge.splat import floaters, fused_losses, kernel
from nbs_edge.splat import losses as L
from nbs_edge.splat.camera_opt import CameraCorrections
from nbs_edge.splat.checkpoint import read_checkpoint, write_checkpoint
from nbs_edge.splat.densify import DensifyStrategy
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.touch_loss import touch_depth_l1
from nbs_edge.splat.views import TrainingView

Callback = Callable[["Trainer", int], None]
PHASES = ("render", "losses", "backward", "optimizer", "densify")  # StepResult.phases: loss backward in backward


@dataclass
class StepResult:
    """What one step did: total loss, each weighted term, the view, model size, densification."""

    step: int
    loss: float
    terms: dict[str, float]
    view: int
    num_gaussians: int
    densify: dict = field(default_factory=dict)
    seconds: float = 0.0
    phases: dict[str, float] = field(default_factory=dict)  # seconds: render, losses, backward, optimizer, densify
    floaters: int = 0  # Gaussians whose opacity the free-space regulariser decayed this step


def scene_extent_of(views: Sequence[TrainingView], model: Gaussians) -> float:
    """3DGS scene extent: 1.1 x the largest camera distance from the camera centroid; with fewer than
    two distinct cameras, the radius of the Gaussians' means around their median; 1.0 if neither."""
    if len(views) >= 2:
        centres = np.stack([v.T_world_camera[:3, 3] for v in views])
        r = float(np.linalg.norm(centres - centres.mean(0), axis=1).max())
        if r > 1e-6:
            return 1.1 * r
    if model.num_gaussians >= 2:
        m = model.means.detach()
        r = float((m - m.median(dim=0).values).norm(dim=-1).max())
        if r > 1e-6:
            return 1.1 * r
    return 1.0


class Trainer:
    """Thin loop over the model, losses, densification and camera corrections."""

    def __init__(self, model: Gaussians, views: Sequence[TrainingView] = (), cfg: TrainConfig | None = None,
                 splat: SplatConfig | None = None, scene_extent: float | None = None, seed: int = 0,
                 backend: str | None = None) -> None:
        self.cfg = cfg or TrainConfig()
        self.splat = splat or SplatConfig()
        self.backend = backend or self.splat.backend
        model.validate()
        self.model = model
        self.views: list[TrainingView] = []
        self.step_count = 0
        self.generator = torch.Generator().manual_seed(seed)
        self._lock = threading.RLock()
        self._callbacks: list[tuple[int, Callback]] = []
        self._order: list[int] = []
        self.scene_extent = float(scene_extent) if scene_extent else scene_extent_of(list(views), model)
        self.optimizer = model.make_optimizer(self.cfg.lr, self.scene_extent)
        self.strategy = DensifyStrategy(self.cfg.densify, self.scene_extent)
        self.strategy.reset_stats(model.num_gaussians)
        self.cameras = CameraCorrections(0, self.cfg.lr.camera, self.cfg.camera_opt.enabled)
        self.last: StepResult | None = None
        self._fixed_background: Tensor | None = None
        for v in views:
            self.add_view(v)

    # ----------------------------------------------------------------- growing the problem

    def add_view(self, view: TrainingView) -> int:
        """Add a training view (usable from any thread, at any step); returns its index. The new
        view is the next one trained on."""
        if not isinstance(view, TrainingView):
            raise DataError(f"Trainer.add_view: expected a TrainingView, got {type(view).__name__}")
        with self._lock:
            self.views.append(view)
            self.cameras.add_views(1)
            index = len(self.views) - 1
            self._order.append(index)
            return index

    def add_gaussians(self, means: Tensor, scales: Tensor, quats: Tensor | None = None,
                      opacities: Tensor | float = 0.1, colors: Tensor | None = None,
                      extras: Tensor | None = None) -> int:
        """Append Gaussians (activated values, e.g. lifted from a new view); Adam state stays aligned."""
        with self._lock:
            n = self.model.append(means, scales, quats, opacities, colors, extras, optimizer=self.optimizer)
            self.strategy.on_extend(n)
            return n

    def every(self, k: int, fn: Callback) -> None:
        """Call ``fn(trainer, step)`` after every ``k``-th step (outside the trainer lock)."""
        if k <= 0:
            raise DataError(f"Trainer.every: k must be positive, got {k}")
        self._callbacks.append((k, fn))

    def snapshot(self) -> Gaussians:
        """A detached copy of the current model (for scoring in another thread)."""
        with self._lock:
            return Gaussians.from_state_dict(self.model.state_dict())

    # ----------------------------------------------------------------- one step

    def active_sh_degree(self, step: int | None = None) -> int:
        s = self.step_count if step is None else step
        return min(self.splat.sh_degree, self.model.sh_degree, s // self.splat.sh_increase_every)

    def _next_view(self) -> int:
        if not self._order:
            self._order = torch.randperm(len(self.views), generator=self.generator).tolist()
        return self._order.pop()

    def step(self) -> StepResult:
        """One optimisation step on one view; DataError (state untouched) on bad data."""
        with self._lock:
            if not self.views:
                raise DataError("Trainer.step: no training views; add_view first")
            rng = self.generator.get_state()
            order = list(self._order)
            try:
                with kernel.scoped_threads(self.splat.raster_threads):
                    result = self._step()
            except Exception:
                self.optimizer.zero_grad(set_to_none=True)
                self.cameras.optimizer.zero_grad(set_to_none=True)
                self.generator.set_state(rng)
                self._order = order
                raise
            self.last = result
        for k, fn in self._callbacks:
            if result.step % k == 0:
                fn(self, result.step)
        return result

    def _touch_losses(self, view: TrainingView, out) -> dict[str, Tensor]:
        """The terms of a depth-only touch view: its weighted depth L1 (splat.touch_loss), nothing else."""
        w = self.cfg.losses.touch_depth
        if w <= 0:
            return {}
        return {"touch_depth": w * touch_depth_l1(out.depth_normalized, view.depth, view.valid_mask, view.depth_weight)}

    def _losses(self, view: TrainingView, index: int, out, step: int) -> dict[str, Tensor]:
        if view.depth_only:  # a touch view: no image, mask, normal or camera terms
            return self._touch_losses(view, out)
        w = self.cfg.losses
        terms: dict[str, Tensor] = {}
        rgb = out.color[..., :3]
        valid = view.valid_mask
        depth = out.depth_normalized
        depth_target, depth_mode, depth_weight = None, "none", w.depth_term_weight()
        # hybrid = the Pearson term (native, below) + the confidence-weighted metric term (torch, after)
        image_mode = "pearson" if w.depth_mode == "hybrid" else w.depth_mode
        if image_mode != "none" and depth_weight > 0:
            depth_target = view.pearson_target if image_mode == "pearson" else view.depth
            depth_mode = image_mode if depth_target is not None else "none"
        normal_target = view.target_normals() if w.normal > 0 and out.normals is not None else None
        use_mask = w.mask_bce > 0 and view.object_mask is not None and self.model.num_extras
        # one native pass for the image terms (the same values as below); kernel-v1 / reference keep torch's losses
        if self.backend in ("auto", "kernel") and fused_losses.available(rgb):
            f = fused_losses.image_losses(
                rgb, view.image, valid, depth, depth_target, depth_mode, valid,
                out.normals if normal_target is not None else None, *(normal_target or (None, None)),
                out.color[..., 3] if use_mask else None, view.object_mask if use_mask else None)
            image_terms = {"rgb_l1": (w.rgb_l1, f["l1"]), "ssim": (w.ssim, 1.0 - f["ssim"]),
                           "depth": (depth_weight if depth_mode != "none" else 0.0, f["depth"]),
                           "depth_tv": (w.depth_tv, f["depth_tv"]),
                           "normal": (w.normal if normal_target is not None else 0.0, f["normal"]),
                           "mask_bce": (w.mask_bce if use_mask else 0.0, f["mask_bce"])}
            terms.update({name: weight * value for name, (weight, value) in image_terms.items() if weight > 0})
        else:
            if w.rgb_l1 > 0:
                terms["rgb_l1"] = w.rgb_l1 * L.l1_loss(rgb, view.image, valid)
            if w.ssim > 0:
                terms["ssim"] = w.ssim * (1.0 - L.ssim(rgb, view.ssim_target()))
            if depth_mode == "pearson":
                terms["depth"] = depth_weight * L.pearson_depth_loss(depth, depth_target, valid)
            elif depth_mode == "mse":
                terms["depth"] = depth_weight * L.depth_mse_loss(depth, depth_target, valid)
            elif depth_mode == "l1":
                terms["depth"] = depth_weight * L.depth_l1_loss(depth, depth_target, valid)
            if w.depth_tv > 0:
                terms["depth_tv"] = w.depth_tv * L.depth_tv_loss(depth)
            if normal_target is not None:
                terms["normal"] = w.normal * L.normal_loss(out.normals, normal_target[0], normal_target[1])
            if use_mask:
                terms["mask_bce"] = w.mask_bce * L.mask_bce_loss(out.color[..., 3], view.object_mask, valid)
        if w.depth_mode == "hybrid" and w.hybrid_metric_weight > 0 and view.depth is not None \
                and view.depth_confidence is not None:  # an empty confidence map adds nothing (loss 0)
            terms["depth_metric"] = w.hybrid_metric_weight * L.confidence_depth_loss(
                depth, view.depth, view.depth_confidence, valid)
        n = self.model.num_gaussians
        if w.scale_reg > 0 and n and step % w.scale_reg_every == 0:
            terms["scale_reg"] = w.scale_reg * L.scale_ratio_loss(self.model.scales, w.scale_reg_ratio)
        if w.flatten > 0 and n:
            terms["flatten"] = w.flatten * L.flatten_loss(self.model.scales)
        if self.cameras.enabled and self.cfg.camera_opt.l2 > 0:
            terms["camera_l2"] = self.cfg.camera_opt.l2 * self.cameras.penalty(index)
        return terms

    def _background(self) -> Tensor:
        """[3 + E] background of this step: random RGB (trainer RNG) or the configured colour; extras 0."""
        channels = 3 + self.model.num_extras
        if self.splat.random_background:
            return torch.cat([torch.rand(3, generator=self.generator), torch.zeros(channels - 3)])
        if self._fixed_background is None or self._fixed_background.shape[0] != channels:
            rgb = torch.tensor(self.splat.background, dtype=torch.float32)
            self._fixed_background = torch.cat([rgb, torch.zeros(channels - 3)])
        return self._fixed_background

    def _step(self) -> StepResult:
        t0 = time.perf_counter()
        step = self.step_count + 1
        index = self._next_view()
        view = self.views[index]
        cam = view.raster_camera
        if self.cameras.enabled and not view.depth_only:  # a touch view's pose comes from the arm
            cam = type(cam)(viewmat=self.cameras.apply(index, cam.viewmat), K=cam.K, width=cam.width,
                            height=cam.height, near=cam.near, far=cam.far)
        background = self._background()
        need_normals = self.cfg.losses.normal > 0 and (view.normals is not None or view.depth is not None)
        for group in self.optimizer.param_groups:
            if group["name"] == "means":
                group["lr"] = Gaussians.means_lr(self.cfg.lr, self.scene_extent, step, self.cfg.steps)
        marks = [time.perf_counter()]
        out = self.model.render(cam, self.active_sh_degree(step), background, extras=True, normals=need_normals,
                                backend=self.backend)
        self.strategy.step_pre_backward(out)
        marks.append(time.perf_counter())
        terms = self._losses(view, index, out, step)
        loss = torch.stack(list(terms.values())).sum() if terms else torch.zeros(())
        marks.append(time.perf_counter())
        if not bool(torch.isfinite(loss)):
            bad = [k for k, v in terms.items() if not bool(torch.isfinite(v))]
            raise DataError(f"Trainer.step {step}: non-finite loss terms {bad} on view '{view.name}'")
        if loss.requires_grad:
            loss.backward()
            self._check_grads(step, view)
            marks.append(time.perf_counter())
            self.optimizer.step()
            self.optimizer.zero_grad(set_to_none=True)
            self.cameras.step()
        else:
            marks.append(marks[-1])
        decayed = self._decay_floaters()
        marks.append(time.perf_counter())
        report = self.strategy.step_post_backward(self.model, self.optimizer, out, step, self.generator)
        marks.append(time.perf_counter())
        self.step_count = step
        values = {k: float(v.detach()) for k, v in terms.items()}
        phases = dict(zip(PHASES, (b - a for a, b in zip(marks, marks[1:], strict=False)), strict=True))
        return StepResult(step=step, loss=float(loss.detach()), terms=values, view=index,
                          num_gaussians=self.model.num_gaussians, densify=report, seconds=time.perf_counter() - t0,
                          phases=phases, floaters=decayed)

    def _decay_floaters(self) -> int:
        """The free-space regulariser (``floaters``): decay the opacity of Gaussians a view sees through."""
        w = self.cfg.losses
        if w.floater_decay <= 0 or not self.model.num_gaussians:
            return 0
        free = floaters.free_space_mask(self.model.means, self.views, w.floater_margin_m, w.floater_radius_px)
        return floaters.decay_opacities(self.model.params["opacities"].data, free, w.floater_decay)

    def _check_grads(self, step: int, view: TrainingView) -> None:
        """DataError if a gradient holds NaN/inf (one sum per tensor: any NaN/inf makes it non-finite)."""
        params = list(self.model.params.items()) + [("camera", self.cameras.deltas)]
        named = [(name, p.grad) for name, p in params if p.grad is not None]
        if not named:
            return
        sums = torch.stack([g.sum() for _, g in named])
        if not bool(torch.isfinite(sums).all()):
            bad = [name for (name, g) in named if not bool(torch.isfinite(g).all())] or [n for n, _ in named]
            raise DataError(f"Trainer.step {step}: non-finite gradient of {bad} on view '{view.name}'")

    # ----------------------------------------------------------------- loop

    def train(self, steps: int, progress: bool = False) -> list[StepResult]:
        """Run ``steps`` steps (with a rich progress bar if ``progress``); returns their results."""
        results = []
        if not progress:
            for _ in range(steps):
                results.append(self.step())
            return results
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        columns = (TextColumn("train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                   TimeRemainingColumn())
        with Progress(*columns, transient=True) as bar:
            task = bar.add_task("train", total=steps, info="")
            for _ in range(steps):
                r = self.step()
                results.append(r)
                bar.update(task, advance=1, info=f"loss {r.loss:.4f}  N={r.num_gaussians}")
        return results

    # ----------------------------------------------------------------- checkpoints

    def state_dict(self, include_views: bool = True) -> dict:
        with self._lock:
            return {"step": self.step_count, "model": self.model.state_dict(),
                    "optimizer": self.optimizer.state_dict(), "strategy": self.strategy.state_dict(),
                    "camera": self.cameras.state_dict(), "rng": self.generator.get_state(),
                    "view_order": list(self._order), "scene_extent": self.scene_extent,
                    "views": [v.to_dict() for v in self.views] if include_views else [],
                    "num_views": len(self.views),
                    "config": {"train": self.cfg.model_dump(mode="json"), "splat": self.splat.model_dump(mode="json")}}

    def save_checkpoint(self, path: str | Path, include_views: bool = True) -> Path:
        return write_checkpoint(self.state_dict(include_views), path)

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore model, optimizer, strategy, camera corrections, RNG, view order and step from ``path``.

        Views saved in the checkpoint replace the current ones; a checkpoint without views needs the
        same number of views already added. Nothing changes if the file is rejected (DataError)."""
        state = read_checkpoint(path)
        self.load_state_dict(state)

    def load_state_dict(self, state: dict) -> None:
        try:
            model = Gaussians.from_state_dict(state["model"])
            optimizer = model.make_optimizer(self.cfg.lr, float(state["scene_extent"]))
            optimizer.load_state_dict(state["optimizer"])
            views = [TrainingView.from_dict(d) for d in state["views"]]
            num_views = int(state.get("num_views", len(views)))
            cameras = CameraCorrections(0, self.cfg.lr.camera, self.cfg.camera_opt.enabled)
            cameras.load_state_dict(state["camera"])
            strategy = DensifyStrategy(self.cfg.densify)
            strategy.load_state_dict(state["strategy"])
            generator = torch.Generator()
            generator.set_state(state["rng"])
        except DataError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise DataError(f"Trainer checkpoint: cannot restore ({type(exc).__name__}: {exc})") from None
        with self._lock:
            if not views and num_views != len(self.views):
                raise DataError(f"Trainer checkpoint: has no views and was made with {num_views} views, "
                                f"the trainer has {len(self.views)}")
            if cameras.num_views != (len(views) or len(self.views)) or strategy.grad2d.shape[0] != len(model):
                raise DataError("Trainer checkpoint: inconsistent sizes (camera corrections / statistics vs model)")
            self.model, self.optimizer, self.cameras, self.strategy = model, optimizer, cameras, strategy
            self.generator = generator
            if views:
                self.views = views
            self._order = [int(i) for i in state["view_order"]]
            self.scene_extent = float(state["scene_extent"])
            self.step_count = int(state["step"])

    def refined_pose(self, index: int) -> np.ndarray:
        """T_world_camera [4, 4] float64 of view ``index`` with its learned correction applied."""
        with self._lock:
            T = torch.from_numpy(self.views[index].T_world_camera)
            return self.cameras.corrected_T_world_camera(index, T).numpy()

    def export_ply(self, path: str | Path) -> Path:
        from nbs_edge.splat.ply import save_ply

        with self._lock:
            return save_ply(self.model, path)

    def evaluate(self, views: Sequence[TrainingView], gt_depths: Sequence[Tensor | None] | None = None) -> dict:
        """Held-out metrics of the current model (see metrics.evaluate)."""
        from nbs_edge.splat.metrics import Lpips, evaluate

        model = self.snapshot()
        return evaluate(model, views, gt_depths, Lpips(self.splat.lpips_weights), backend=self.backend)
