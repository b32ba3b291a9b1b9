"""Adaptive density control (3DGS / gsplat ``DefaultStrategy`` spirit) with splatfacto defaults.

The trainer calls ``step_pre_backward`` before ``loss.backward()`` (so the 2D means keep their
gradient) and ``step_post_backward`` after the optimizer step. Between warm-up and
``stop_split_step``, every ``every`` steps the strategy

- clones Gaussians whose mean 2D-gradient norm (NDC units, as 3DGS) exceeds ``grad_threshold`` and
  whose largest scale is at most ``size_threshold * scene_extent``,
- splits the large ones with a high gradient into two samples of their own distribution (scale / 1.6),
- culls those with opacity below ``cull_alpha`` (and, after the first opacity reset, those larger
  than ``cull_scale * scene_extent``),
- every ``reset_every`` refinements clamps opacities to ``2 * cull_alpha``.

Every row operation goes through ``Gaussians.select/extend`` so Adam moments follow their Gaussian
(new rows start at 0) and the accumulated statistics follow too. Cloned and split rows name their
parent (``Gaussians.row_parent``); ``last_index_map`` [N] gives, after each refinement, every row's
index before it (itself, or the row it was cloned or split from; -1 for none).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from nbs_edge.config import DensifyConfig
from nbs_edge.errors import DataError
from nbs_edge.splat.model import Gaussians, _logit
from nbs_edge.splat.project import quat_to_rotmat
from nbs_edge.splat.types import RenderOutput

SPLIT_SAMPLES = 2
SPLIT_SHRINK = 1.6


@dataclass
class DensifyStrategy:
    """Densification schedule and its running statistics (``grad2d``, ``count`` per Gaussian)."""

    cfg: DensifyConfig = field(default_factory=DensifyConfig)
    scene_extent: float = 1.0
    grad2d: Tensor = field(default_factory=lambda: torch.zeros(0))  # [N] summed NDC gradient norms
    count: Tensor = field(default_factory=lambda: torch.zeros(0))  # [N] times visible
    refinements: int = 0
    last_report: dict = field(default_factory=dict)
    last_index_map: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))  # [N] (docstring)

    # ----------------------------------------------------------------- bookkeeping

    def reset_stats(self, n: int) -> None:
        self.grad2d = torch.zeros(n)
        self.count = torch.zeros(n)

    def _check(self, model: Gaussians) -> None:
        if self.grad2d.shape[0] != model.num_gaussians:
            raise DataError(f"DensifyStrategy: statistics for {self.grad2d.shape[0]} Gaussians, "
                            f"model has {model.num_gaussians}; call on_extend/on_select with every row change")

    def on_extend(self, m: int) -> None:
        """``m`` Gaussians were appended to the model (e.g. lifted from a new view)."""
        self.grad2d = torch.cat([self.grad2d, torch.zeros(m)])
        self.count = torch.cat([self.count, torch.zeros(m)])

    def on_select(self, index: Tensor) -> None:
        self.grad2d = self.grad2d[index]
        self.count = self.count[index]

    # ----------------------------------------------------------------- trainer hooks

    def step_pre_backward(self, info: RenderOutput) -> None:
        """Keep the gradient of the (non-leaf) projected means for the densification statistic."""
        if self.cfg.enabled and info.means2d.requires_grad:
            info.means2d.retain_grad()

    def step_post_backward(self, model: Gaussians, optimizer: torch.optim.Optimizer, info: RenderOutput,
                           step: int, generator: torch.Generator | None = None) -> dict:
        """Accumulate statistics of this step, refine when the schedule says so; returns what changed."""
        if not self.cfg.enabled:
            return {}
        if self.grad2d.shape[0] != model.num_gaussians:
            self._check(model)
        if step < self.cfg.stop_split_step:
            self._accumulate(info)
        if step <= self.cfg.warmup_steps or step % self.cfg.every != 0:
            return {}
        return self.refine(model, optimizer, step, generator)

    def _accumulate(self, info: RenderOutput) -> None:
        grad = info.means2d.grad
        if grad is None or grad.shape[0] == 0:
            return
        H, W = info.alpha.shape
        visible = (info.radii > 0).to(self.grad2d.dtype)
        scale = grad.new_tensor([W / 2.0, H / 2.0])
        ndc = (grad.detach() * scale).norm(dim=-1)
        self.grad2d.add_(ndc * visible)
        self.count.add_(visible)

    # ----------------------------------------------------------------- refinement

    def refine(self, model: Gaussians, optimizer: torch.optim.Optimizer, step: int,
               generator: torch.Generator | None = None) -> dict:
        """One refinement: grow (before stop_split_step), prune, maybe reset opacities."""
        self._check(model)
        ids_before = model.row_ids.clone()
        self.refinements += 1
        report = {"step": step, "cloned": 0, "split": 0, "pruned": 0, "reset": False}
        if step < self.cfg.stop_split_step:
            report["cloned"], report["split"] = self._grow(model, optimizer, generator)
        report["pruned"] = self._prune(model, optimizer)
        if step < self.cfg.stop_split_step and self.refinements % self.cfg.reset_every == 0:
            self.reset_opacities(model, optimizer)
            report["reset"] = True
        self.reset_stats(model.num_gaussians)
        self.last_index_map = model.rows_from(ids_before)
        report["gaussians"] = model.num_gaussians
        self.last_report = report
        return report

    def _grow(self, model: Gaussians, optimizer: torch.optim.Optimizer,
              generator: torch.Generator | None) -> tuple[int, int]:
        avg = self.grad2d / self.count.clamp_min(1)
        high = avg > self.cfg.grad_threshold
        small = model.scales.detach().amax(dim=-1) <= self.cfg.size_threshold * self.scene_extent
        clone = high & small
        split = high & ~small
        # respect the size cap: keep the highest-gradient candidates
        room = self.cfg.max_gaussians - model.num_gaussians
        wanted = int(clone.sum()) + (SPLIT_SAMPLES - 1) * int(split.sum())
        if wanted > room:
            cand = clone | split
            cost = torch.where(split, SPLIT_SAMPLES - 1, 1).to(torch.int64)
            order = torch.argsort(torch.where(cand, avg, torch.full_like(avg, -1.0)), descending=True)
            fits = torch.cumsum(cost[order], 0) <= max(room, 0)
            keep = torch.zeros_like(cand)
            keep[order[fits]] = True
            keep &= cand
            clone &= keep
            split &= keep
        n_clone = int(clone.sum())
        if n_clone:
            self.duplicate(model, optimizer, clone)
            split = torch.cat([split, torch.zeros(n_clone, dtype=torch.bool)])
        n_split = int(split.sum())
        if n_split:
            self.split(model, optimizer, split, generator)
        return n_clone, n_split

    def _prune(self, model: Gaussians, optimizer: torch.optim.Optimizer) -> int:
        with torch.no_grad():
            prune = model.opacities < self.cfg.cull_alpha
            if self.refinements > self.cfg.reset_every:
                prune |= model.scales.amax(dim=-1) > self.cfg.cull_scale * self.scene_extent
        n = int(prune.sum())
        if n:
            self.remove(model, optimizer, prune)
        return n

    # ----------------------------------------------------------------- row operations

    def duplicate(self, model: Gaussians, optimizer: torch.optim.Optimizer | None, mask: Tensor) -> None:
        """Append copies of the rows in ``mask`` [N] bool (moments of the copies start at 0)."""
        rows = {k: model.params[k].detach()[mask] for k in model.params}
        model.extend(rows, optimizer, parents=model.row_ids[mask])
        self.on_extend(int(mask.sum()))

    def split(self, model: Gaussians, optimizer: torch.optim.Optimizer | None, mask: Tensor,
              generator: torch.Generator | None = None) -> None:
        """Replace each row in ``mask`` by SPLIT_SAMPLES samples of its Gaussian, scales / 1.6.

        The kept rows come first (in order), the new ones are appended."""
        p = {k: v.detach()[mask] for k, v in model.params.items()}
        parents = model.row_ids[mask].repeat(SPLIT_SAMPLES)  # rows below are sample-major too
        m = p["means"].shape[0]
        scales = torch.exp(p["scales"])
        R = quat_to_rotmat(p["quats"])
        noise = torch.randn(SPLIT_SAMPLES, m, 3, generator=generator)
        offsets = torch.einsum("nij,nj,bnj->bni", R, scales, noise)
        rows = {"means": (p["means"][None] + offsets).reshape(-1, 3),
                "scales": torch.log(scales / SPLIT_SHRINK).repeat(SPLIT_SAMPLES, 1)}
        for k in ("quats", "opacities", "sh0", "shN", "extras"):
            rows[k] = p[k].repeat((SPLIT_SAMPLES,) + (1,) * (p[k].dim() - 1))
        self.remove(model, optimizer, mask)
        model.extend(rows, optimizer, parents=parents)
        self.on_extend(SPLIT_SAMPLES * m)

    def remove(self, model: Gaussians, optimizer: torch.optim.Optimizer | None, mask: Tensor) -> None:
        """Delete the rows in ``mask`` [N] bool."""
        keep = ~mask
        model.select(keep, optimizer)
        self.on_select(keep)

    def reset_opacities(self, model: Gaussians, optimizer: torch.optim.Optimizer | None) -> None:
        """Clamp opacities to at most 2 * cull_alpha; their Adam moments restart at 0."""
        cap = float(_logit(torch.tensor(min(2.0 * self.cfg.cull_alpha, 0.99))))

        def param_fn(name: str, v: Tensor) -> Tensor:
            return torch.clamp_max(v, cap) if name == "opacities" else v

        def state_fn(name: str, _key: str, v: Tensor) -> Tensor:
            return torch.zeros_like(v) if name == "opacities" else v

        model.update_rows(param_fn, state_fn, optimizer)

    # ----------------------------------------------------------------- state

    def state_dict(self) -> dict:
        return {"grad2d": self.grad2d.clone(), "count": self.count.clone(), "refinements": self.refinements,
                "scene_extent": self.scene_extent}

    def load_state_dict(self, state: dict) -> None:
        try:
            self.grad2d = state["grad2d"].clone()
            self.count = state["count"].clone()
            self.refinements = int(state["refinements"])
            self.scene_extent = float(state["scene_extent"])
        except KeyError as exc:
            raise DataError(f"DensifyStrategy state: missing entry {exc}") from None
