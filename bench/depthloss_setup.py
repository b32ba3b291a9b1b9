"""One depth-supervision trial: the few-shot capture of bench.fewshot on a scene, trained as the runtime trains
(lifted per-mask aligned depth with the object channel, RGB + normal + mask losses, camera optimisation), with
one depth loss and one regulariser (bench.depthloss runs and reports it).

Candidates (``loss+regulariser``):

- losses: ``pearson`` (against the globally aligned depth, the paper's online choice and the runtime's default
  before issue 19), ``mse`` and ``l1`` (against the per-mask aligned depth), ``hybrid`` (Pearson plus a depth MSE
  weighted by the confidence map: where a supported sensor reading agrees with the aligned depth);
  weights: the modes' defaults (``config.DEPTH_MODE_WEIGHTS``: 0.1, 10, 1, 0.1 + 10).
- regularisers: ``none``, ``freespace`` (opacity decay of Gaussians in front of a view's confident surface,
  ``FLOATER_DECAY`` per step, ``splat.floaters``).
"""

from __future__ import annotations

import numpy as np
import torch

from bench.fewshot_setup import Capture
from nbs_edge.config import LossConfig, PriorsConfig, SplatConfig, TrainConfig
from nbs_edge.priors import lift_views
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView

SCENES = ["bunny", "table", "mirror-like"]
LOSSES = ["pearson", "mse", "l1", "hybrid"]
REGULARISERS = ["none", "freespace"]
CANDIDATES = [f"{loss}+{reg}" for loss in LOSSES for reg in REGULARISERS]
BASELINE = "pearson+none"  # the runtime default before issue 19
FLOATER_DECAY = 0.01  # per step: a floater seen through by a view halves in ~70 steps
LIFT_FRACTION = 0.02  # examples/demo.toml's priors.lifting.fraction


def split(candidate: str) -> tuple[str, str]:
    loss, _, reg = candidate.partition("+")
    if loss not in LOSSES or reg not in REGULARISERS:
        raise ValueError(f"depthloss: unknown candidate {candidate!r}; known: {', '.join(CANDIDATES)}")
    return loss, reg


def candidate_losses(candidate: str) -> LossConfig:
    """The runtime's LossConfig with the candidate's depth mode (its default weight) and regulariser."""
    loss, reg = split(candidate)
    return LossConfig(depth_mode=loss, floater_decay=FLOATER_DECAY if reg == "freespace" else 0.0)


def train_config(candidate: str, steps: int) -> TrainConfig:
    """The runtime's TrainConfig (camera optimisation, normals, mask BCE on) sized for ``steps``."""
    cfg = TrainConfig(steps=steps, losses=candidate_losses(candidate))
    cfg.densify.warmup_steps = max(50, steps // 6)
    cfg.densify.every = max(25, steps // 20)
    cfg.densify.max_gaussians = 60_000
    return cfg


def splat_config(steps: int, threads: int) -> SplatConfig:
    return SplatConfig(sh_degree=1, sh_increase_every=max(1, steps // 2), torch_threads=threads)


def training_views(cap: Capture) -> list[TrainingView]:
    """The runtime's training views (supervisor.views.training_view): per-mask aligned depth and its confidence,
    the globally aligned depth as the Pearson target, the object mask; reported poses."""
    out = []
    for v, p in zip(cap.views, cap.priors, strict=True):
        obj = p.object_mask.astype(np.float32) if p.object_mask is not None else None
        out.append(TrainingView(v.rgb.astype(np.float32) / 255.0, v.camera, v.T_world_camera, depth=p.depth,
                                mono_depth=p.depth_global, object_mask=obj, name=f"train{v.view_id}",
                                depth_confidence=p.confidence.astype(np.float32)))
    return out


def initial_model(cap: Capture, seed: int, sh_degree: int) -> Gaussians:
    """Lifted from the per-mask aligned depth with the object logit channel (supervisor.bootstrap)."""
    lifting = PriorsConfig().lifting.model_copy(update={"fraction": LIFT_FRACTION})
    g = lift_views(cap.views, [p.depth for p in cap.priors], lifting, [p.object_mask for p in cap.priors], seed=seed)
    t = g.as_tensors()
    extras = torch.where(t["is_object"], 2.0, -2.0).reshape(-1, 1).float()
    return Gaussians.create(t["means"], t["scales"], t["quats"], t["opacities"], t["colors"], extras,
                            sh_degree=sh_degree, extra_channels=1)


def confidence_stats(cap: Capture) -> list[dict]:
    """Per view: confident pixel share, and mean |aligned - truth| on confident / other pixels with truth (m)."""
    rows = []
    for p, gt in zip(cap.priors, cap.truths, strict=True):
        truth = gt.depth > 0
        conf = p.confidence & truth
        rest = ~p.confidence & truth & (p.depth > 0)
        err = np.abs(p.depth - gt.depth)
        rows.append({"view": p.view_id, "confident_share": float(p.confidence.mean()),
                     "error_confident_m": float(err[conf].mean()) if conf.any() else None,
                     "error_other_m": float(err[rest].mean()) if rest.any() else None,
                     "object_confident_share": float(p.confidence[gt.object_mask].mean())
                     if gt.object_mask.any() else None})
    return rows
