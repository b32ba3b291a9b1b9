"""Which depth supervision a run trains with, and what it reports about it.

- ``resolve(cfg)``: the configured losses, or, when ``camera.depth_reliable`` is false, the scale-free
  Pearson loss with the metric terms and the free-space regulariser off (they trust the sensor's metric
  depth); with the ``fallback`` event that says so.
- ``note_empty_confidence``: a view whose depth confidence map is empty gets no metric depth term (the
  hybrid loss's or the free-space regulariser's); a ``fallback`` event records it.
"""

from __future__ import annotations

from nbs_edge.config import METRIC_DEPTH_MODES, LossConfig, NbsConfig
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.events import Event, EventLog


def resolve(cfg: NbsConfig) -> tuple[NbsConfig, Event | None]:
    """(the config the run trains with, the event recording a fallback or None)."""
    losses = cfg.train.losses
    metric = losses.depth_mode in METRIC_DEPTH_MODES
    if cfg.camera.depth_reliable or not (metric or losses.floater_decay > 0):
        return cfg, None
    fallback = losses.model_copy(update={"depth_mode": "pearson" if metric else losses.depth_mode,
                                         "depth_weight": None if metric else losses.depth_weight,
                                         "floater_decay": 0.0})
    out = cfg.model_copy(deep=True)
    out.train.losses = LossConfig.model_validate(fallback.model_dump())
    was = f"depth_mode '{losses.depth_mode}'" + (f", floater_decay {losses.floater_decay}"
                                                 if losses.floater_decay > 0 else "")
    msg = (f"camera.depth_reliable = false: train.losses {was} fall back to depth_mode "
           f"'{out.train.losses.depth_mode}' without the free-space regulariser (the sensor's metric depth is "
           "not trusted)")
    return out, Event("fallback", "depth_supervision", msg, {
        "configured": losses.depth_mode, "used": out.train.losses.depth_mode,
        "floater_decay_configured": losses.floater_decay})


def uses_confidence(losses: LossConfig) -> bool:
    """Whether the losses read a view's depth confidence (the hybrid metric term, the free-space regulariser)."""
    return (losses.depth_mode == "hybrid" and losses.hybrid_metric_weight > 0) or losses.floater_decay > 0


def note_empty_confidence(view: TrainingView, losses: LossConfig, events: EventLog) -> bool:
    """Record a ``fallback`` event when ``view``'s confidence map is empty and the losses use it; True then."""
    if not uses_confidence(losses):
        return False
    c = view.depth_confidence
    if c is not None and bool((c > 0).any()):
        return False
    events.emit(Event("fallback", "depth_supervision", f"view {view.name}: empty depth confidence map (no sensor "
                      "reading corroborates its aligned depth); its metric depth term is skipped",
                      {"view": view.name, "depth_mode": losses.depth_mode}))
    return True
