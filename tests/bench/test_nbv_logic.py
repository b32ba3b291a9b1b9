"""The next-best-view benchmark's own logic: shared trial data, the candidate offer, statistics, schema."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from bench.nbv import PAPER_PSNR, paired_margin, result_document, run_method, summarise, write_markdown
from bench.nbv_setup import Sizes, Trial, build_trial, split_capture

TINY = Sizes(width=32, height=24, capture_views=9, eval_views=2, initial_views=3, candidates=3, views_to_add=2,
             select_every=6, steps=16, max_gaussians=600)


@pytest.fixture(scope="module")
def tiny_trial() -> Trial:
    return build_trial("bunny", 3, TINY, "exact")


def _pool_trial(n_pool: int, seed: int, candidates: int) -> Trial:
    sizes = Sizes(candidates=candidates)
    return Trial("bunny", seed, None, [], [object()] * n_pool, [], {}, sizes)  # type: ignore[list-item, arg-type]


def test_split_is_a_seeded_partition():
    init, pool = split_capture(40, 6, seed=1)
    assert len(init) == 6 and len(pool) == 34
    assert sorted(init + pool) == list(range(40))
    assert split_capture(40, 6, seed=1) == (init, pool)
    assert split_capture(40, 6, seed=2)[0] != init


def test_split_needs_a_pool():
    from nbs_edge.errors import DataError

    with pytest.raises(DataError, match="more captured views"):
        split_capture(6, 6, seed=0)


def test_candidate_offer_is_shared_and_excludes_taken_views():
    a, b = _pool_trial(20, 5, 4), _pool_trial(20, 5, 4)
    for k in range(3):
        assert a.candidates(k, set()) == b.candidates(k, set())  # same seed and round: same offer
    first = a.candidates(0, set())
    assert len(first) == 4 and len(set(first)) == 4 and all(0 <= i < 20 for i in first)
    after = a.candidates(0, {first[0]})
    assert first[0] not in after and after[:3] == first[1:]  # the next untaken of the same permutation
    assert a.candidates(1, set()) != first or a.candidates(2, set()) != first  # rounds draw their own order
    assert _pool_trial(20, 6, 4).candidates(0, set()) != first
    assert set(a.candidates(0, set(range(18)))) == {18, 19}  # fewer than `candidates` left: all of them


def test_trial_is_deterministic(tiny_trial):
    again = build_trial("bunny", 3, TINY, "exact")
    assert [v.name for v in again.initial] == [v.name for v in tiny_trial.initial]
    assert [v.name for v in again.pool] == [v.name for v in tiny_trial.pool]
    for a, b in zip(again.initial + again.pool, tiny_trial.initial + tiny_trial.pool, strict=True):
        assert torch.equal(a.image, b.image)
        np.testing.assert_array_equal(a.T_world_camera, b.T_world_camera)
        assert torch.equal(a.depth, b.depth)
    for k in tiny_trial.init_tensors:
        assert torch.equal(again.init_tensors[k], tiny_trial.init_tensors[k])
    names = {v.name for v in tiny_trial.initial} | {v.name for v in tiny_trial.pool}
    assert len(names) == TINY.capture_views  # initial and pool partition the capture
    assert not names & {v.name for v in tiny_trial.heldout}


def test_initial_model_is_a_fresh_copy(tiny_trial):
    a, b = tiny_trial.initial_model(), tiny_trial.initial_model()
    assert a.num_gaussians == b.num_gaussians == len(tiny_trial.init_tensors["means"])
    with torch.no_grad():
        a.means.add_(1.0)
    assert torch.equal(b.means, tiny_trial.initial_model().means)


@pytest.mark.parametrize("method", ["random", "farthest", "fisher-depth"])
def test_run_picks_offered_pool_views(tiny_trial, method):
    r = run_method(tiny_trial, method, seed=3)
    assert len(r["picks"]) == TINY.views_to_add and len(set(r["picks"])) == TINY.views_to_add
    taken: set[int] = set()
    for k, pick in enumerate(r["picks"]):
        assert pick in tiny_trial.candidates(k, taken)
        taken.add(pick)
    assert r["views"] == TINY.initial_views + TINY.views_to_add
    assert math.isfinite(r["psnr"]) and 0 < r["ssim"] <= 1


def test_farthest_pick_is_the_farthest_offered_view(tiny_trial):
    r = run_method(tiny_trial, "farthest", seed=3)
    offer = tiny_trial.candidates(0, set())
    taken = np.stack([v.T_world_camera[:3, 3] for v in tiny_trial.initial])
    dist = [np.min(np.linalg.norm(taken - tiny_trial.pool[i].T_world_camera[:3, 3], axis=1)) for i in offer]
    assert r["picks"][0] == offer[int(np.argmax(dist))]


def _runs() -> list[dict]:
    rows = []
    vals = {"random": [20.0, 21.0, 23.0], "fisher-depth": [21.0, 21.5, 24.5]}
    for m, ps in vals.items():
        for seed, p in enumerate(ps):
            rows.append({"scene": "bunny", "method": m, "seed": seed, "psnr": p, "ssim": 0.5 + seed / 10,
                         "d_abs": 0.1 * (seed + 1), "d_abs_o": math.nan if seed == 0 else 0.2})
    return rows


def test_summary_mean_and_population_std():
    s = summarise(_runs())
    r = s["bunny"]["random"]
    assert r["psnr"] == pytest.approx(np.mean([20, 21, 23]))
    assert r["psnr_std"] == pytest.approx(np.std([20, 21, 23]))
    assert r["ssim"] == pytest.approx(0.6) and r["d_abs"] == pytest.approx(0.2)
    assert r["d_abs_o"] == pytest.approx(0.2) and r["d_abs_o_std"] == pytest.approx(0.0)  # NaN left out
    assert r["n"] == 3


def test_paired_margin():
    m = paired_margin(_runs(), "bunny", "fisher-depth", "random")
    diffs = np.array([1.0, 0.5, 1.5])
    assert m["margin_db"] == pytest.approx(diffs.mean())
    assert m["paired_std_db"] == pytest.approx(diffs.std())
    assert m["wins"] == 3 and m["seeds"] == 3
    seed_std = max(np.std([20, 21, 23]), np.std([21, 21.5, 24.5]))
    assert m["seed_std_db"] == pytest.approx(seed_std)
    assert m["exceeds_seed_std"] is bool(diffs.mean() > seed_std)
    assert paired_margin(_runs(), "table", "fisher-depth", "random") is None


def test_result_schema_and_markdown(tmp_path):
    doc = result_document(_runs(), Sizes(), [0, 1, 2], {"threads": 2, "hessian": "exact", "minutes": 1.0})
    doc = json.loads(json.dumps(doc))  # JSON-serialisable
    assert doc["seeds"] == [0, 1, 2] and doc["steps"] == Sizes().steps
    for m in ("random", "fisher-depth"):
        assert {"psnr", "psnr_std", "ssim", "d_abs"} <= set(doc["scenes"]["bunny"][m])
    assert doc["margins"]["bunny"]["margin_db"] == pytest.approx(1.0)
    md = tmp_path / "nbv.md"
    write_markdown(doc, md)
    text = md.read_text()
    assert "| random | 21.33 +- 1.25 |" in text
    assert f"{PAPER_PSNR['fisher-depth']:.2f}" in text and "+1.00 dB" in text
