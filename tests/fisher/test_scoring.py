"""score(c) = sum H_cand / (H_train + lambda): gain and hessian mixes, reductions, unseen share, mask, H_train
accumulation, bad input."""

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


def test_score_formula_combined_hessian_per_parameter_and_per_gaussian():
    hc, ht = _h(0), _h(1)
    train = HTrain(N, P)
    train.add(ht)
    w = ScoreWeights(0.3, 2.0, "hessian")
    Hc, Ht = 0.3 * hc.rgb + 2.0 * hc.depth, 0.3 * ht.rgb + 2.0 * ht.depth
    assert score(hc, train, w, lam=0.1) == pytest.approx(float((Hc / (Ht + 0.1)).sum()), rel=1e-12)
    expected = float((Hc.sum(1) / (Ht.sum(1) + 0.1)).sum())
    assert score(hc, train, w, lam=0.1, reduction="per_gaussian") == pytest.approx(expected, rel=1e-12)


def test_score_formula_combined_gain_is_the_papers_sum_of_gains():
    """I = alpha I_C + beta I_D, each gain with its own ratio (per parameter and per Gaussian)."""
    hc, ht = _h(10), _h(11)
    train = HTrain(N, P)
    train.add(ht)
    w = ScoreWeights(0.3, 2.0, "gain")
    lam = 0.1
    expected = 0.3 * float((hc.rgb / (ht.rgb + lam)).sum()) + 2.0 * float((hc.depth / (ht.depth + lam)).sum())
    assert score(hc, train, w, lam=lam) == pytest.approx(expected, rel=1e-12)
    expected = (0.3 * float((hc.rgb.sum(1) / (ht.rgb.sum(1) + lam)).sum())
                + 2.0 * float((hc.depth.sum(1) / (ht.depth.sum(1) + lam)).sum()))
    assert score(hc, train, w, lam=lam, reduction="per_gaussian") == pytest.approx(expected, rel=1e-12)
    assert score(hc, train, w, lam=lam) != pytest.approx(score(hc, train, ScoreWeights(0.3, 2.0, "hessian"), lam))


def test_gain_keeps_the_colour_weight_where_the_hessian_mix_loses_it():
    """lambda -> 0: the hessian mix's ratio of a colour-only Gaussian is the same for any alpha; the gain
    mix scales it by alpha (FISHERRF.md)."""
    hc, ht = _h(12), _h(13)
    hc.depth[0], ht.depth[0] = 0.0, 0.0  # Gaussian 0 is known through colour only
    train = HTrain(N, P)
    train.add(ht)
    from nbs_edge.fisher.scoring import ratio_rows

    def row0(w):
        if w.combine == "hessian":
            return float(ratio_rows(combine(hc, w), combine(train, w), 1e-12)[0])
        return float(w.rgb * ratio_rows(hc.rgb, train.rgb, 1e-12)[0])

    assert row0(ScoreWeights(0.1, 1.0, "hessian")) == pytest.approx(row0(ScoreWeights(1.0, 1.0, "hessian")))
    assert row0(ScoreWeights(0.1, 1.0, "gain")) == pytest.approx(0.1 * row0(ScoreWeights(1.0, 1.0, "gain")))


def test_unseen_share_is_the_part_of_the_score_from_gaussians_without_training_information():
    from nbs_edge.fisher.scoring import score_parts

    hc, ht = _h(14), _h(15)
    ht.rgb[[1, 3]] = 0.0
    ht.depth[[1, 3]] = 0.0  # no training view saw Gaussians 1 and 3
    train = HTrain(N, P)
    train.add(ht)
    lam = 1e-3
    for w in (ScoreWeights.preset("depth"), ScoreWeights.preset("combined"), ScoreWeights.preset("combined-hessian")):
        parts = score_parts(hc, train, w, lam)
        assert parts.total == pytest.approx(score(hc, train, w, lam), rel=1e-12)
        if w.combine == "gain":
            rows = w.rgb * (hc.rgb / (ht.rgb + lam)).sum(1) + w.depth * (hc.depth / (ht.depth + lam)).sum(1)
        else:
            rows = (combine(hc, w) / (combine(ht, w) + lam)).sum(1)
        assert parts.unseen == pytest.approx(float(rows[[1, 3]].sum()), rel=1e-12)
        assert parts.dominated  # two unseen rows at 1/lambda outweigh three seen ones
    assert not score_parts(hc, train, ScoreWeights.preset("depth"), 10.0).dominated  # a large prior: not
    assert score_parts(hc, HTrain(N, P), ScoreWeights.preset("rgb"), lam).unseen_share == pytest.approx(1.0)


def test_presets_and_config_overrides():
    assert ScoreWeights.preset("rgb") == ScoreWeights(1.0, 0.0)
    assert ScoreWeights.preset("depth") == ScoreWeights(0.0, 1.0)
    assert ScoreWeights.preset("combined") == ScoreWeights(0.1, 1.0, "gain")
    assert ScoreWeights.preset("combined-hessian") == ScoreWeights(0.1, 1.0, "hessian")
    assert ScoreWeights.from_config(FisherConfig(strategy="fisher-combined")) == ScoreWeights(0.1, 1.0)
    assert ScoreWeights.from_config(FisherConfig(strategy="fisher-combined-hessian", rgb_weight=0.5)) == \
        ScoreWeights(0.5, 1.0, "hessian")
    with pytest.raises(DataError, match="combine"):
        ScoreWeights(1.0, 1.0, "sum")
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
    for w in (ScoreWeights.preset("combined"), ScoreWeights.preset("combined-hessian")):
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
    inf_rgb = ViewHessian(hc.rgb.clone(), hc.depth.clone(), "x")
    inf_rgb.rgb[4, 0] = math.inf  # the colour output's entry, under each way of combining the outputs
    for preset in ("combined", "combined-hessian", "rgb"):
        with pytest.raises(DataError, match="H_cand has NaN/inf entries for 1 Gaussians"):
            score(inf_rgb, train, ScoreWeights.preset(preset))
    with pytest.raises(DataError, match="NaN"):
        train.add(bad)
    assert train.num_views == 1  # nothing was added
    poisoned = HTrain(N, P)
    poisoned.depth[1, 2] = math.inf
    with pytest.raises(DataError, match="H_train has NaN"):
        score(hc, poisoned, ScoreWeights.preset("depth"))
    with pytest.raises(DataError, match="remap"):
        score(hc, HTrain(N + 1, P), ScoreWeights.preset("depth"))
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


def test_reciprocal_is_cached_per_state_and_follows_every_change():
    hc, ht = _h(16), _h(17)
    train = HTrain(N, P)
    train.add(ht)
    w = ScoreWeights.preset("combined")
    first = score(hc, train, w, 1e-3)
    assert train.reciprocal("rgb", 1e-3, "per_parameter") is train.reciprocal("rgb", 1e-3, "per_parameter")
    train.add(ht)  # in place: a new state, a new reciprocal
    expected = 0.1 * float((hc.rgb / (2 * ht.rgb + 1e-3)).sum()) + float((hc.depth / (2 * ht.depth + 1e-3)).sum())
    assert score(hc, train, w, 1e-3) == pytest.approx(expected, rel=1e-12) and expected < first
    train.depth[0] = 0.0  # even a direct write
    assert score(hc, train, w, 1e-3) > expected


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
