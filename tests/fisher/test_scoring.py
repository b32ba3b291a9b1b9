"""score(c) = sum H_cand / (H_train + lambda): weights, reductions, mask, H_train accumulation, bad input."""

from __future__ import annotations

import math

import pytest
import torch

from nbs_edge.config import FisherConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import ViewHessian, exact_hessian
from nbs_edge.fisher.scoring import HTrain, ScoreWeights, apply_mask, combine, score, score_matrices

N, P = 5, 14


def _h(seed: int, scale: float = 1.0) -> ViewHessian:
    g = torch.Generator().manual_seed(seed)
    return ViewHessian(scale * torch.rand(N, P, generator=g, dtype=torch.float64),
                       scale * torch.rand(N, P, generator=g, dtype=torch.float64), "test")


def test_score_formula_per_parameter_and_per_gaussian():
    hc, ht = _h(0), _h(1)
    train = HTrain(N, P)
    train.add(ht)
    w = ScoreWeights(0.3, 2.0)
    Hc, Ht = 0.3 * hc.rgb + 2.0 * hc.depth, 0.3 * ht.rgb + 2.0 * ht.depth
    assert score(hc, train, w, lam=0.1) == pytest.approx(float((Hc / (Ht + 0.1)).sum()), rel=1e-12)
    expected = float((Hc.sum(1) / (Ht.sum(1) + 0.1)).sum())
    assert score(hc, train, w, lam=0.1, reduction="per_gaussian") == pytest.approx(expected, rel=1e-12)


def test_presets_and_config_overrides():
    assert ScoreWeights.preset("rgb") == ScoreWeights(1.0, 0.0)
    assert ScoreWeights.preset("depth") == ScoreWeights(0.0, 1.0)
    assert ScoreWeights.preset("combined") == ScoreWeights(0.1, 1.0)
    assert ScoreWeights.from_config(FisherConfig(strategy="fisher-combined")) == ScoreWeights(0.1, 1.0)
    assert ScoreWeights.from_config(FisherConfig(strategy="fisher-rgb", depth_weight=0.5)) == ScoreWeights(1.0, 0.5)
    h = _h(2)
    torch.testing.assert_close(combine(h, ScoreWeights.preset("rgb")), h.rgb)
    torch.testing.assert_close(combine(h, ScoreWeights.preset("depth")), h.depth)
    with pytest.raises(DataError, match="preset"):
        ScoreWeights.preset("touch")


def test_object_mask_zeroes_off_object_gaussians_only_in_h_cand():
    hc, ht = _h(3), _h(4)
    train = HTrain(N, P)
    train.add(ht)
    prob = torch.tensor([0.9, 0.5, 0.2, 0.51, 1.0])
    masked = apply_mask(hc.depth, prob)
    assert float(masked[[1, 2]].abs().max()) == 0.0
    torch.testing.assert_close(masked[[0, 3, 4]], hc.depth[[0, 3, 4]])
    w = ScoreWeights.preset("depth")
    expected = float((masked / (ht.depth + 1e-6)).sum())
    assert score(hc, train, w, object_prob=prob) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(DataError, match="mask"):
        apply_mask(hc.depth, prob[:3])


def test_zero_training_views_and_blind_candidate_are_defined():
    hc = _h(5)
    empty = HTrain(N, P)
    w = ScoreWeights.preset("combined")
    assert score(hc, empty, w, lam=1e-6) == pytest.approx(float(combine(hc, w).sum()) / 1e-6, rel=1e-12)
    blind = ViewHessian(torch.zeros(N, P, dtype=torch.float64), torch.zeros(N, P, dtype=torch.float64), "x")
    assert score(blind, empty, w) == 0.0


def test_nan_and_shape_errors_are_typed():
    hc, ht = _h(6), _h(7)
    train = HTrain(N, P)
    train.add(ht)
    bad = ViewHessian(hc.rgb.clone(), hc.depth.clone(), "x")
    bad.depth[2, 3] = math.nan
    with pytest.raises(DataError, match="H_cand has NaN"):
        score(bad, train, ScoreWeights.preset("depth"))
    with pytest.raises(DataError, match="NaN"):
        train.add(bad)
    assert train.num_views == 1  # nothing was added
    with pytest.raises(DataError, match="remap"):
        score_matrices(torch.zeros(3, P), torch.zeros(4, P), 1e-6)
    with pytest.raises(DataError, match="lambda"):
        score_matrices(torch.zeros(3, P), torch.zeros(3, P), 0.0)


def test_htrain_accumulates_incrementally(tiny):
    from tests.fisher.conftest import orbit_cameras

    params, _ = tiny
    cams = orbit_cameras(3, radius=2.0, target=(0.0, 0.0, 2.5))
    hs = [exact_hessian(params, c) for c in cams]
    acc = HTrain(params.num_gaussians, P)
    for h in hs:
        acc.add(h)
    torch.testing.assert_close(acc.rgb, sum(h.rgb for h in hs))
    torch.testing.assert_close(acc.depth, HTrain.recompute(hs, params.num_gaussians, P).depth)
    assert acc.num_views == 3


def test_htrain_follows_densification():
    acc = HTrain(N, P)
    acc.add(_h(8))
    before = acc.rgb.clone()
    acc.select(torch.tensor([4, 0, 2]))  # prune 1 and 3, reorder
    torch.testing.assert_close(acc.rgb, before[[4, 0, 2]])
    acc.extend(2)  # new Gaussians: never seen
    assert acc.num_gaussians == 5 and float(acc.rgb[3:].abs().max()) == 0.0
    acc.extend(1, parents=torch.tensor([1]))  # a clone of row 1 inherits it
    torch.testing.assert_close(acc.rgb[5], before[0])
    acc.select(torch.tensor([True, False, True, True, False, True]))
    assert acc.num_gaussians == 4
    with pytest.raises(DataError, match="does not match"):
        acc.add(_h(9))
