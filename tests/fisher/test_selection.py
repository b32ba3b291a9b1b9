"""Strategies behind one interface; greedy batches; anytime selection under a budget; bad input."""

from __future__ import annotations

import math
import time

import pytest
import torch

from nbs_edge.config import FisherConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian
from nbs_edge.fisher.scoring import HTrain, ScoreWeights
from nbs_edge.fisher.selection import (
    FarthestStrategy,
    FisherStrategy,
    RandomStrategy,
    SelectionContext,
    make_strategy,
)
from tests.fisher.conftest import camera_looking_at, orbit_cameras

N, P = 4, 14


class _FixedHessians(FisherStrategy):
    """Fisher selection over pre-made Hessians (keyed by candidate), optionally slow."""

    def __init__(self, table, cost_s=0.0, **kw):
        super().__init__(ScoreWeights.preset("depth"), lam=1e-3, **kw)
        self.table, self.cost_s = table, cost_s
        self.durations: list[float] = []

    def hessian(self, params, camera, background=None):
        t0 = time.perf_counter()
        time.sleep(self.cost_s)
        self.durations.append(time.perf_counter() - t0)
        return self.table[id(camera)]


def _hess(rows: list[float]) -> ViewHessian:
    d = torch.zeros(N, P, dtype=torch.float64)
    d[:, 0] = torch.tensor(rows, dtype=torch.float64)
    return ViewHessian(torch.zeros_like(d), d, "test")


def _ctx(**kw) -> SelectionContext:
    kw.setdefault("h_train", HTrain(N, P))
    return SelectionContext(params=object(), **kw)  # the fixed-Hessian strategy never reads params


def test_greedy_batch_accounts_for_what_the_first_pick_adds():
    cams = orbit_cameras(3)
    hs = [_hess([10, 10, 0, 0]), _hess([10, 10, 0, 0]), _hess([0, 0, 6, 6])]  # A, A', B
    s = _FixedHessians({id(c): h for c, h in zip(cams, hs, strict=True)})
    sel = s.select(cams, _ctx(), k=2)
    assert sel.best in (0, 1) and sel.chosen[1] == 2  # not the duplicate of the first pick
    assert sel.n_scored == 3 and sel.scores[2] < sel.scores[0]
    assert sel.ranked()[-1] == 2


def test_anytime_stops_at_budget_with_best_so_far():
    cams = orbit_cameras(10)
    table = {id(c): _hess([float(i), 1, 1, 1]) for i, c in enumerate(cams)}
    s = _FixedHessians(table, cost_s=0.05)
    t0 = time.perf_counter()
    sel = s.select(cams, _ctx(), budget_s=0.12)
    took = time.perf_counter() - t0
    assert 1 <= sel.n_scored < 10
    # at most one candidate's cost over the budget (plus slack for scoring and scheduling)
    assert took <= 0.12 + max(s.durations) + 0.05
    assert sel.best == sel.n_scored - 1  # scores grow with the index: best so far is the last scored
    assert all(math.isnan(x) for x in sel.scores[sel.n_scored:])
    zero = s.select(cams, _ctx(), budget_s=0.0)
    assert zero.n_scored == 1 and zero.best == 0  # always one candidate


def test_failed_candidates_are_skipped_and_reported():
    cams = orbit_cameras(3)
    bad = _hess([1, 1, 1, 1])
    bad.depth[0, 0] = math.nan
    s = _FixedHessians({id(cams[0]): bad, id(cams[1]): _hess([1, 2, 3, 4]), id(cams[2]): _hess([1, 1, 1, 1])})
    sel = s.select(cams, _ctx())
    assert sel.best == 1 and 0 in sel.errors and "NaN" in sel.errors[0] and math.isnan(sel.scores[0])
    all_bad = _FixedHessians({id(c): bad for c in cams}).select(cams, _ctx())
    assert all_bad.best is None and all_bad.chosen == [] and len(all_bad.errors) == 3


def test_empty_candidate_list_for_every_strategy():
    for strategy in ("random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined", "fisher-combined-hessian"):
        sel = make_strategy(FisherConfig(strategy=strategy), seed=0).select([], _ctx())
        assert sel.best is None and sel.n_scored == 0 and sel.scores == []


def test_fisher_needs_a_model():
    with pytest.raises(DataError, match="params"):
        make_strategy(FisherConfig(strategy="fisher-depth")).select(orbit_cameras(2), SelectionContext())


def test_farthest_takes_the_view_farthest_from_taken_ones():
    taken = [camera_looking_at((0.0, 0.0, 0.0))]
    cands = [camera_looking_at((0.3, 0, 0)), camera_looking_at((0, 2.0, 0.5)), camera_looking_at((1.0, 0, 0))]
    sel = FarthestStrategy().select(cands, SelectionContext(taken=taken), k=2)
    assert sel.chosen == [1, 2]
    assert sel.scores[0] == pytest.approx(0.3)
    assert FarthestStrategy().select(cands, SelectionContext()).best == 0  # nothing taken yet


def test_random_is_seeded_and_covers_candidates():
    cams = orbit_cameras(6)
    a = RandomStrategy(seed=3).select(cams, None, k=3)
    b = RandomStrategy(seed=3).select(cams, None, k=3)
    assert a.chosen == b.chosen and len(set(a.chosen)) == 3
    picks = {RandomStrategy(seed=s).select(cams).best for s in range(40)}
    assert len(picks) >= 4


def test_make_strategy_uses_config():
    s = make_strategy(FisherConfig(strategy="fisher-combined", variant="channel_sum", reduction="per_gaussian",
                                   hutchinson_probes=4, method="hutchinson", **{"lambda": 1e-3}))
    assert isinstance(s, FisherStrategy) and s.weights == ScoreWeights(0.1, 1.0)
    assert (s.variant, s.reduction, s.probes, s.method, s.lam, s.name) == (
        "channel_sum", "per_gaussian", 4, "hutchinson", 1e-3, "fisher-combined")
    s = make_strategy(FisherConfig(strategy="fisher-combined-hessian", sh_coefficients=False))
    assert s.weights == ScoreWeights(0.1, 1.0, "hessian") and not s.sh_coefficients


def test_selection_reports_candidates_dominated_by_unseen_gaussians():
    """Candidate 0 sees only Gaussian 3, which no training view saw: its score is the 1/lambda term."""
    cams = orbit_cameras(2)
    h_train = HTrain(N, P)
    h_train.add(_hess([5, 5, 5, 0]))
    s = _FixedHessians({id(cams[0]): _hess([0, 0, 0, 1]), id(cams[1]): _hess([4, 4, 4, 0])})
    s.keep_hessians = True
    sel = s.select(cams, _ctx(h_train=h_train))
    assert sel.lambda_dominated == [0] and sel.unseen_share[0] == pytest.approx(1.0)
    assert sel.unseen_share[1] == 0.0 and sel.best == 0  # 1 / 1e-3 beats 3 * 4 / 5
    assert sel.hessians is not None and set(sel.hessians) == {0, 1} and sel.h_train is h_train
    s.keep_hessians = False
    assert s.select(cams, _ctx(h_train=h_train)).hessians is None


def test_real_fisher_selection_on_tiny_scene(tiny):
    params, _ = tiny
    cams = orbit_cameras(4, radius=2.0, target=(0.0, 0.0, 2.5))
    s = make_strategy(FisherConfig(strategy="fisher-depth", method="exact"))
    first = s.select(cams, SelectionContext(params=params))
    assert first.n_scored == 4 and first.best == max(range(4), key=lambda i: first.scores[i])
    h_train = HTrain(params.num_gaussians, P)
    h_train.add(s.hessian(params, cams[first.best]))
    again = s.select(cams, SelectionContext(params=params, h_train=h_train))
    assert again.scores[first.best] < first.scores[first.best]  # the taken view now informs less
    assert again.best != first.best
