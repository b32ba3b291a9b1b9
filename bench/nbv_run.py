"""One next-best-view run: train from a trial's initial views, add one selected pool view per round.

``run_task(...)`` is the sweep task (bench.sweep): it builds the (deterministic) trial once per worker and
returns a JSON record. Fisher strategies keep H_train in the ``ViewSelector``'s ``HTrainCache`` (as the
supervisor does) and record per round: the offer, the scores, each
candidate's unseen (1/lambda) share, the cache's action and time, and the same candidates rescored under
every (lambda, reduction) of ``RESCORE_GRID`` (for the ranking study of ``--lambda-sweep``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict

from bench.nbv_setup import Sizes, Trial, build_trial
from nbs_edge.fisher.h_train_cache import HTrainCache
from nbs_edge.fisher.scoring import REDUCTIONS, score
from nbs_edge.fisher.selection import FisherStrategy, Selection
from nbs_edge.fisher.view_selector import ViewSelector
from nbs_edge.splat.metrics import evaluate
from nbs_edge.splat.trainer import Trainer

METRICS = ("psnr", "ssim", "d_abs", "d_abs_o")
LAMBDAS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
RESCORE_GRID = [(lam, red) for red in REDUCTIONS for lam in LAMBDAS]


def grid_key(lam: float, reduction: str) -> str:
    return f"{lam:g}/{reduction}"


def _nan_to_none(xs: list[float]) -> list[float | None]:
    return [None if math.isnan(x) else x for x in xs]


def rescore(sel: Selection, strategy: FisherStrategy) -> dict[str, list[float | None]]:
    """The selection's candidates scored again under every (lambda, reduction) of RESCORE_GRID."""
    if not sel.hessians or sel.h_train is None:
        return {}
    out = {}
    for lam, red in RESCORE_GRID:
        row = [math.nan] * len(sel.scores)
        for i, h in sel.hessians.items():
            row[i] = score(h, sel.h_train, strategy.weights, lam, red)
        out[grid_key(lam, red)] = _nan_to_none(row)
    return out


def run_method(trial: Trial, method: str, seed: int, fisher: dict | None = None,
               time_rebuild: bool = False) -> dict:
    """Train from the trial's initial views, adding one selected pool view every select_every steps.

    ``fisher``: FisherConfig overrides (e.g. {"lambda_": 1e-3, "reduction": "per_gaussian"}).
    ``time_rebuild``: also time a from-scratch H_train each round (the cache's saving, measured).
    """
    cfg = trial.cfg.model_copy(deep=True)
    cfg.fisher.strategy = method  # type: ignore[assignment]
    for k, v in (fisher or {}).items():
        setattr(cfg.fisher, k, v)
    sizes = trial.sizes
    trainer = Trainer(trial.initial_model(), list(trial.initial), cfg.train, cfg.splat, seed=seed)
    selector = ViewSelector(cfg.fisher, seed=seed)  # candidates come from the pool
    strategy = selector.strategy
    cache = selector.cache
    if isinstance(strategy, FisherStrategy):
        strategy.keep_hessians = True
    taken: set[int] = set()
    picks: list[int] = []
    rounds: list[dict] = []
    t0 = time.perf_counter()
    for k, at_step in enumerate(sizes.selection_steps()):
        trainer.train(at_step - trainer.step_count)
        offer = trial.candidates(k, taken)
        if not offer:
            break
        snap = trainer.snapshot()
        sel = selector.select(snap, list(trainer.views), [trial.pool[i].raster_camera for i in offer],
                              trainer.active_sh_degree())
        if sel.best is None:
            raise RuntimeError(f"{method}: no candidate could be scored at round {k}: {sel.errors}")
        best = offer[sel.best]
        rec: dict = {"offer": offer, "scores": _nan_to_none(sel.scores), "best": sel.best,
                     "selection_s": sel.elapsed, "gaussians": snap.num_gaussians}
        if isinstance(strategy, FisherStrategy) and cache is not None and cache.last is not None:
            rec.update(unseen_share=_nan_to_none(sel.unseen_share), lambda_dominated=sel.lambda_dominated,
                       h_train=asdict(cache.last), rescored=rescore(sel, strategy))
            if time_rebuild:
                t1 = time.perf_counter()
                HTrainCache(strategy.hessian).get(snap, list(trainer.views), trainer.active_sh_degree())
                rec["h_train_rebuild_s"] = time.perf_counter() - t1
        rounds.append(rec)
        trainer.add_view(trial.pool[best])
        taken.add(best)
        picks.append(best)
    trainer.train(sizes.steps - trainer.step_count)
    train_s = time.perf_counter() - t0
    m = evaluate(trainer.snapshot(), trial.heldout, None, None, trainer.backend)
    return {"scene": trial.scene, "method": method, "seed": seed, "fisher": fisher or {},
            **{k: float(m[k]) for k in METRICS}, "picks": picks, "rounds": rounds,
            "selection_s": [r["selection_s"] for r in rounds], "views": len(trainer.views),
            "gaussians": trainer.model.num_gaussians, "seconds": train_s}


_TRIALS: dict[tuple, Trial] = {}


def run_task(scene: str, seed: int, method: str, sizes: dict, hessian: str = "auto", sims: str = "v2",
             fisher: dict | None = None, time_rebuild: bool = False) -> dict:
    """One (scene, seed, method[, fisher overrides]) run; the trial is built once per worker process."""
    return run_method(cached_trial(scene, seed, Sizes(**sizes), hessian, sims), method, seed, fisher, time_rebuild)


def cached_trial(scene: str, seed: int, sizes: Sizes, hessian: str = "auto", sims: str = "v2") -> Trial:
    """The trial of (scene, seed, sizes, hessian, sims), built once per worker process (the last one is kept)."""
    key = (scene, seed, sizes, hessian, sims)
    if key not in _TRIALS:
        _TRIALS.clear()
        _TRIALS[key] = build_trial(scene, seed, sizes, hessian, sims)
    return _TRIALS[key]
