"""The next-best-view benchmark's own logic: shared trial data, the candidate offer, the protocol, statistics
(paired CIs, ranking study), schema, provenance and staleness."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from bench.common import provenance, stale_reason
from bench.nbv import check_seeds, lambda_document, make_tasks, result_document
from bench.nbv_run import grid_key, run_method
from bench.nbv_setup import Sizes, Trial, build_trial, split_capture
from bench.nbv_stats import PAPER_PSNR, kendall_tau, paired, ranking_study, summarise, write_markdown
from nbs_edge.errors import ConfigError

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


def test_paired_difference_with_a_paired_t_interval():
    from scipy.stats import t

    m = paired(_runs(), "bunny", "fisher-depth", "random")
    diffs = np.array([1.0, 0.5, 1.5])
    half = t.ppf(0.975, 2) * diffs.std(ddof=1) / np.sqrt(3)
    assert m["mean_db"] == pytest.approx(1.0) and m["ci95"] == pytest.approx([1.0 - half, 1.0 + half])
    assert m["wins"] == 3 and m["n"] == 3 and m["excludes_zero"] is bool(1.0 - half > 0)
    assert paired(_runs(), "table", "fisher-depth", "random") is None
    one = [r for r in _runs() if r["seed"] == 0]
    assert paired(one, "bunny", "fisher-depth", "random")["ci95"] is None  # one seed: no interval


def test_result_schema_and_markdown(tmp_path):
    meta = {"threads": 1, "hessian": "exact", "minutes": 1.0, "split": "dev", "sims": "v2",
            **provenance(["bench.nbv"], {"x": 1})}
    doc = json.loads(json.dumps(result_document(_runs(), Sizes(), [0, 1, 2], meta)))  # JSON-serialisable
    assert doc["seeds"] == [0, 1, 2] and doc["heldout"] == 34 and (doc["width"], doc["height"]) == (96, 72)
    assert doc["commit"] and doc["config"] == {"x": 1} and doc["command"].endswith("-m bench.nbv")
    for m in ("random", "fisher-depth"):
        assert {"psnr", "psnr_std", "ssim", "d_abs_o"} <= set(doc["scenes"]["bunny"][m])
    p = doc["paired"]["bunny"]["fisher-depth-vs-random"]
    assert p["mean_db"] == pytest.approx(1.0) and len(p["ci95"]) == 2
    md = tmp_path / "nbv.md"
    write_markdown(doc, md)
    text = md.read_text()
    assert "| random | 21.33 +- 1.25 |" in text
    assert f"{PAPER_PSNR['fisher-depth']:.2f}" in text and "fisher-depth-vs-random: +1.00 dB, 95 % CI [" in text
    assert ("STALE" in text) is bool(stale_reason(doc["commit"], doc["dirty"]))
    doc["commit"], doc["dirty"] = "0" * 40, False
    write_markdown(doc, md)
    assert "**STALE: commit 0000000000 is not an ancestor of HEAD.**" in md.read_text()


def test_stale_reason():
    import subprocess

    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert stale_reason(head, False) is None
    assert stale_reason(head, True) == "made with local changes"
    assert stale_reason(None) == "no commit recorded"
    first = subprocess.run(["git", "rev-list", "--max-parents=0", "HEAD"], capture_output=True,
                           text=True).stdout.split()[0]
    assert stale_reason(first, False) == f"nbs_edge/ changed since {first[:10]}"


def test_protocol_seed_splits_and_tasks():
    check_seeds("dev", [100, 150, 199])
    check_seeds("test", list(range(8)))
    with pytest.raises(ConfigError, match="not in the test split"):
        check_seeds("test", [0, 100])
    with pytest.raises(ConfigError, match="dev split"):
        check_seeds("dev", [3])
    tasks = make_tasks(["bunny", "table"], [100, 101], ["random", "fisher-depth"], Sizes(), "auto", "v2", 1)
    assert [t.key for t in tasks][:2] == ["bunny/s100/random", "bunny/s100/fisher-depth"] and len(tasks) == 8
    grid = make_tasks(["bunny"], [100], ["fisher-depth"], Sizes(), "auto", "v2", 1, lambda_sweep=True)
    assert len(grid) == 12 and {t.kwargs["fisher"]["reduction"] for t in grid} == {"per_parameter", "per_gaussian"}


def test_ranking_study_and_lambda_document():
    base = grid_key(1e-6, "per_parameter")
    rounds = [{"rescored": {base: [3.0, 2.0, 1.0], grid_key(1e-1, "per_parameter"): [1.0, 2.0, 3.0],
                            grid_key(1e-3, "per_gaussian"): [3.0, 1.0, 2.0]}, "best": 0, "lambda_dominated": [0]}]
    runs = []
    for i, (lam, red) in enumerate([(1e-6, "per_parameter"), (1e-1, "per_parameter")]):
        for seed in (100, 101):
            runs.append({"scene": "bunny", "seed": seed, "method": "fisher-depth", "psnr": 20.0 + i + seed % 2,
                         "ssim": 0.5, "d_abs": 0.1, "d_abs_o": 0.1, "rounds": rounds,
                         "fisher": {"lambda_": lam, "reduction": red}})
    study = ranking_study(runs)
    assert study[base]["tau_mean"] == pytest.approx(1.0) and study[base]["same_pick"] == 1.0
    assert study[grid_key(1e-1, "per_parameter")]["tau_mean"] == pytest.approx(-1.0)
    assert study[grid_key(1e-3, "per_gaussian")]["tau_mean"] == pytest.approx(kendall_tau([3, 1, 2], [3, 2, 1]))
    assert study[grid_key(1e-2, "per_parameter")]["tau_mean"] is None  # not rescored here
    doc = json.loads(json.dumps(lambda_document(runs, Sizes(), [100, 101], {"method": "fisher-depth"})))
    row = doc["grid"][grid_key(1e-1, "per_parameter")]
    assert row["psnr"] == pytest.approx(21.5) and row["vs_default"]["mean_db"] == pytest.approx(1.0)
    assert row["dominated"] == 1.0


def test_fisher_runs_record_the_cache_and_the_rescored_grid(tiny_trial):
    r = run_method(tiny_trial, "fisher-depth", seed=3, time_rebuild=True)
    assert len(r["rounds"]) == TINY.views_to_add
    first, second = r["rounds"]
    assert first["h_train"]["action"] == "rebuilt" and first["h_train"]["views_computed"] == TINY.initial_views
    assert second["h_train"]["views_computed"] == 1  # only the view added since (rows carried or reused)
    assert second["h_train"]["action"] in ("carried", "reused") and second["h_train_rebuild_s"] > 0
    assert len(first["rescored"]) == 12 and len(first["unseen_share"]) == len(first["offer"])
    assert first["rescored"][grid_key(1e-6, "per_parameter")] == pytest.approx(first["scores"])
