"""One Next-Best-Touch trial: a fixed vision phase, then touches by each method from the same trained model.

``run_task(scene, seed, sizes, params)`` is the sweep task (bench.sweep). Per (scene, seed):

- vision: a posed sim capture (bench.nbv_setup: sim sensors and priors; on ``mirror-like`` the sensor depth on
  the mirror object reports the reflection) gives ``vision_views`` training views and ``eval_views`` exact
  held-out renders; the model is trained ``vision_steps`` steps from the lifted Gaussians. That state is the
  start of every method (same views, same model, same RNG).
- touch phase, per method (``none``, ``random-touch``, ``fisher-touch``): ``touches`` rounds, each after
  ``select_touch_every`` steps: candidates (``touch.hull.touch_surface``: the model's surface or the masks'
  visual hull by ``touch.surface_source``, resolved once on the vision-phase model; ``touch.TouchPlanner``, IK; the same RNG per round for every method),
  the method's pick, then down its ranking (at most ``touch.max_attempts``) the touch, emulated on the twin's gel
  (``OfflineTactile``): the gel moves along the approach from the clearance pose until the contact monitor's
  deformation (``touch.ContactMeter`` on the simulated network's depth) passes the threshold (found to 0.05 mm),
  presses ``touch.press_m`` further as the guarded touch does, and that frame is measured (``touch.measure_touch``)
  and added (``touch.supervision``: the depth-only view and the contact Gaussians). No arm moves: the arm's
  timing and the joint-move sweep check are the supervisor's, not measured here. ``none`` trains the same steps.
- metrics on the held-out views: PSNR, D-ABS-O; the surface error (``touch.evaluation.surface_error``, mean of
  its two directions) against the object's true surface samples; the top-quartile fraction of the touches
  against the pre-touch (vision-phase) object depth-error field.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from bench.nbv_setup import Sizes, Trial, build_trial
from nbs_edge.config import NbsConfig, TouchConfig
from nbs_edge.fisher.h_train_cache import HTrainCache
from nbs_edge.hal.readings import Provenance, TactileFrame
from nbs_edge.planning.kinematics import Gen3Kinematics
from nbs_edge.sims.sensors import TactileReading
from nbs_edge.sims.sim_tactile import CALIBRATION_ID, SimTactileDepth
from nbs_edge.sims.truth import SimTruth
from nbs_edge.sims.world import SimWorld
from nbs_edge.splat.metrics import evaluate
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView
from nbs_edge.touch.candidates import TouchCandidate, TouchPlanner
from nbs_edge.touch.contact import ContactMeter
from nbs_edge.touch.evaluation import (
    local_errors,
    object_depth_error,
    probe_camera,
    project,
    surface_error,
    top_quartile_fraction,
)
from nbs_edge.touch.hull import surface_source, touch_surface
from nbs_edge.touch.measure import TouchMeasurement, measure_touch
from nbs_edge.touch.selection import FisherTouchStrategy, make_touch_strategy
from nbs_edge.touch.supervision import contact_gaussians, contact_seeds, touch_view

METHODS = ("none", "random-touch", "fisher-touch")
COARSE_STEP_M = 1e-3
FINE_TOL_M = 5e-5
REFERENCE_SAMPLES = 300  # true object surface samples whose pre-touch local errors set the top quartile


@dataclass(frozen=True)
class TouchSizes:
    """How big one touch trial is."""

    width: int = 96
    height: int = 72
    vision_views: int = 8
    eval_views: int = 34  # held-out views: the NBV protocol's 34 (issue 15)
    vision_steps: int = 600
    touches: int = 10
    select_touch_every: int = 60
    tail_steps: int = 120
    candidates: int = 20
    max_gaussians: int = 3000

    @property
    def touch_steps(self) -> int:
        return self.touches * self.select_touch_every + self.tail_steps

    @property
    def steps(self) -> int:
        return self.vision_steps + self.touch_steps

    def nbv_sizes(self) -> Sizes:
        """The capture and schedule of bench.nbv_setup: every captured view but one is a vision view."""
        return Sizes(width=self.width, height=self.height, capture_views=self.vision_views + 1,
                     eval_views=self.eval_views, initial_views=self.vision_views, candidates=1, views_to_add=0,
                     select_every=self.vision_steps, steps=self.steps, max_gaussians=self.max_gaussians)


class OfflineTactile:
    """The twin's gel against the scene at chosen poses (no arm), with the simulated DenseTact network."""

    def __init__(self, world: SimWorld, cfg: NbsConfig) -> None:
        self.world = world
        self.device_id = cfg.tactile.id
        self.camera = world.tactile.camera
        self._truth: dict[int, TactileReading] = {}
        self.depth = SimTactileDepth(self, cfg.sim.tactile, world.scene.seed)

    def ground_truth(self, seq: int) -> TactileReading:
        return self._truth[seq]

    def frame(self, T_base_sensor: np.ndarray) -> TactileFrame:
        reading = self.world.touch(T_base_sensor)
        seq = len(self._truth)
        self._truth[seq] = reading
        return TactileFrame(reading.image, CALIBRATION_ID, Provenance.now(self.device_id, seq), reading.camera,
                            reading.T_base_sensor.copy())


@dataclass
class OfflineOutcome:
    status: str  # "contact", "no_contact", "early_contact"
    measurement: TouchMeasurement | None = None
    contact_travel_m: float = math.nan  # past the expected surface (negative: nearer than expected)


def offline_touch(tac: OfflineTactile, cand: TouchCandidate, cfg: TouchConfig) -> OfflineOutcome:
    """The guarded touch of ``cand`` emulated on the gel (module docstring)."""
    z = cand.approach

    def at(s: float) -> np.ndarray:
        T = cand.T_base_sensor.copy()
        T[:3, 3] += s * z
        return T

    start, end = -(cfg.standoff_m + cfg.clearance_m), cfg.max_overtravel_m
    reference = tac.frame(at(start))
    if tac.ground_truth(reference.provenance.seq).in_contact:
        return OfflineOutcome("early_contact")
    meter = ContactMeter(tac.depth, reference, cfg)

    def pressed(s: float) -> tuple[bool, float]:
        d, _ = meter.measure(tac.frame(at(s)))
        return d > cfg.contact_threshold, d

    lo, s = start, start + COARSE_STEP_M
    while s <= end + 1e-12 and not pressed(s)[0]:
        lo, s = s, s + COARSE_STEP_M
    if s > end + 1e-12:
        return OfflineOutcome("no_contact")
    hi = s
    while hi - lo > FINE_TOL_M:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if pressed(mid)[0] else (mid, hi)
    at_rest = pressed(hi)[1]
    limit = cfg.max_press_depth_m - cfg.press_speed_m_s * cfg.reaction_time_s
    s_cap = hi + max(0.0, min(cfg.press_m, end - hi, limit - at_rest))
    frame = tac.frame(at(s_cap))
    radial = meter.radial_depth(frame)
    m = measure_touch(radial, meter.reference_depth, tac.camera, at(s_cap), cfg, tac.device_id)
    return OfflineOutcome("contact", m, hi)


def _none_to_nan(xs: list[float]) -> list[float | None]:
    return [None if not math.isfinite(x) else float(x) for x in xs]


@dataclass
class PreTouch:
    """What every method is measured against: the vision-phase model, the true surface, the local errors."""

    model: Any  # Gaussians
    truth_points: np.ndarray  # [N, 3] the object's true surface samples
    probe: Any  # touch.evaluation.ProbeTruth
    reference_errors: np.ndarray  # [REFERENCE_SAMPLES] pre-touch local errors at true surface samples
    shown: int  # the held-out view of the figure
    surface_source: str  # where every method's candidates come from ("model" or "hull"; touch.hull)


def run_method(trial: Trial, start: dict, method: str, sizes: TouchSizes, tac: OfflineTactile, planner: TouchPlanner,
               pre: PreTouch) -> dict:
    """The touch phase of one method from the vision-phase trainer state ``start``; its held-out record."""
    cfg = trial.cfg.model_copy(deep=True)
    cfg.touch.strategy = method  # type: ignore[assignment]
    trainer = Trainer(trial.initial_model(), [], cfg.train, cfg.splat, seed=trial.seed)
    trainer.load_state_dict(copy.deepcopy(start))  # the optimizer would update shared moments in place
    strategy = make_touch_strategy(cfg.touch, cfg.fisher, seed=trial.seed)
    cache = HTrainCache(strategy.hessian, orphans="zero") if isinstance(strategy, FisherTouchStrategy) else None
    rounds: list[dict] = []
    points: list[list[float]] = []
    normals: list[list[float]] = []
    table_z = tac.world.scene.table_height
    t0 = time.perf_counter()
    for j in range(sizes.touches):
        trainer.train(sizes.select_touch_every)
        if method == "none":
            continue
        model = trainer.snapshot()
        surface = touch_surface(model, list(trainer.views), cfg.touch, np.asarray(cfg.scene.object_center),
                                cfg.planning.table_height_m, pre.surface_source)
        cands = planner.generate(surface, rng=np.random.default_rng([trial.seed, j, 0x70C4]))
        t1 = time.perf_counter()
        h_train = cache.get(model, list(trainer.views), trainer.active_sh_degree()) if cache and cands else None
        sel = strategy.select(cands, model, h_train)
        rec: dict[str, Any] = {"candidates": len(cands), "scores": _none_to_nan(sel.scores),
                               "selection_s": time.perf_counter() - t1, "attempts": [],
                               "surface_points": len(surface.points), "surface_source": pre.surface_source,
                               "surface_below_table": int((surface.points[:, 2] < table_z).sum())}
        for i in sel.ranked()[: cfg.touch.max_attempts]:
            out = offline_touch(tac, cands[i], cfg.touch)
            rec["attempts"].append(out.status)
            if out.status != "contact" or out.measurement is None or not out.measurement.in_contact:
                continue
            seeds = contact_seeds(out.measurement)
            view = touch_view(out.measurement, f"touch-{len(points):03d}", cfg.train.losses.touch_sigma_px)
            g = contact_gaussians(seeds, model, cfg.touch)
            trainer.add_view(view)
            trainer.add_gaussians(g.means, g.scales, g.quats, g.opacities, g.colors, g.extras)
            points.append(seeds.points.mean(axis=0).tolist())
            n = seeds.normals.mean(axis=0)
            normals.append((n / np.linalg.norm(n)).tolist())
            rec.update(chosen=i, contact_travel_m=out.contact_travel_m, gaussians=len(g))
            break
        rounds.append(rec)
    trainer.train(sizes.tail_steps)
    final = trainer.snapshot()
    m = evaluate(final, trial.heldout, None, None, trainer.backend)
    fwd, rev = surface_error(final, pre.truth_points)
    touch_errors = local_errors(pre.model, np.asarray(points).reshape(-1, 3), np.asarray(normals).reshape(-1, 3),
                                pre.probe, trainer.backend)
    frac = top_quartile_fraction(touch_errors, pre.reference_errors)
    uv, inside = project(trial.heldout[pre.shown], np.asarray(points).reshape(-1, 3))
    return {"scene": trial.scene, "seed": trial.seed, "method": method, "psnr": float(m["psnr"]),
            "d_abs_o": float(m["d_abs_o"]), "surface_err_m": 0.5 * (fwd + rev), "surface_err_fwd_m": fwd,
            "surface_err_rev_m": rev, "top_quartile_frac": frac, "touches": len(points),
            "touch_errors_m": _none_to_nan(touch_errors.tolist()), "touch_points": points, "touch_normals": normals,
            "touch_uv": uv[inside].tolist(), "rounds": rounds,
            "steps": trainer.step_count, "gaussians": final.num_gaussians, "seconds": time.perf_counter() - t0}


def touch_config(trial_cfg: NbsConfig, params: dict) -> NbsConfig:
    """The trial's config with the benchmark's touch parameters (``params``: dotted key -> value, e.g.
    ``{"train.losses.touch_depth": 10.0}``), chosen on development seeds."""
    cfg = trial_cfg.model_copy(deep=True)
    for key, value in params.items():
        obj = cfg
        *path, last = key.split(".")
        for p in path:
            obj = getattr(obj, p)
        setattr(obj, last, value)
    return cfg


def run_task(scene: str, seed: int, sizes: dict, params: dict | None = None, methods: list[str] | None = None
             ) -> dict:
    """One (scene, seed): the vision phase once, then every method from it (module docstring)."""
    sz = TouchSizes(**sizes)
    t0 = time.perf_counter()
    trial = build_trial(scene, seed, sz.nbv_sizes())
    trial.cfg = touch_config(trial.cfg, {"touch.candidates": sz.candidates, **(params or {})})
    cfg = trial.cfg
    trainer = Trainer(trial.initial_model(), list(trial.initial), cfg.train, cfg.splat, seed=seed)
    trainer.train(sz.vision_steps)
    start = trainer.state_dict()
    vision = trainer.snapshot()
    world = SimWorld(cfg)
    truth = SimTruth(cfg, world, None).touch_truth()
    probe_cam = probe_camera()

    def probe(T: np.ndarray) -> TrainingView:
        r = world.render_truth(T, probe_cam)
        return TrainingView(r.color_f.copy(), probe_cam, T, depth=r.depth.copy(),
                            object_mask=r.object_mask.astype(np.float32))

    rows = np.random.default_rng([seed, 0x9E7]).choice(len(truth.object_points), REFERENCE_SAMPLES, replace=False)
    reference = local_errors(vision, truth.object_points[rows], truth.object_normals[rows], probe, trainer.backend)
    evals = evaluate(vision, trial.heldout, None, None, trainer.backend)
    shown = int(np.argmax([np.isfinite(object_depth_error(vision, v, trainer.backend)).sum() for v in trial.heldout]))
    error_map = object_depth_error(vision, trial.heldout[shown], trainer.backend)
    source = surface_source(vision, list(trial.initial), cfg.touch, cfg.planning.table_height_m)
    pre = PreTouch(vision, truth.object_points, probe, reference, shown, source)
    planner = TouchPlanner.from_config(cfg, Gen3Kinematics.from_config(cfg))
    vision_s = time.perf_counter() - t0
    runs = [run_method(trial, start, m, sz, OfflineTactile(world, cfg), planner, pre) for m in (methods or METHODS)]
    fwd, rev = surface_error(vision, truth.object_points)
    finite = reference[np.isfinite(reference)]
    return {"scene": scene, "seed": seed, "sizes": asdict(sz), "params": params or {}, "runs": runs,
            "pre_touch": {"psnr": float(evals["psnr"]), "d_abs_o": float(evals["d_abs_o"]),
                          "surface_err_m": 0.5 * (fwd + rev),
                          "local_err_q75_m": float(np.quantile(finite, 0.75)) if len(finite) else math.nan,
                          "reference_seen": int(len(finite))},
            "error_map": {"view": trial.heldout[shown].name, "map": _none_to_nan_map(error_map)},
            "vision_s": vision_s, "seconds": time.perf_counter() - t0}


def _none_to_nan_map(a: np.ndarray) -> list[list[float | None]]:
    return [[None if not math.isfinite(x) else round(float(x), 6) for x in row] for row in a]
