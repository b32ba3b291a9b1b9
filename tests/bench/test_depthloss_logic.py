"""bench.depthloss: candidates, the choice rule, the test-seed criterion, the statistics and the report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from bench import depthloss as D
from bench.depthloss_setup import BASELINE, CANDIDATES, candidate_losses, split, train_config
from nbs_edge.config import LossConfig


def test_candidates_are_losses_times_regularisers():
    assert len(CANDIDATES) == 8 and BASELINE in CANDIDATES
    assert candidate_losses("mse+none").depth_term_weight() == 10.0
    assert candidate_losses("hybrid+freespace").floater_decay > 0
    assert candidate_losses("pearson+none").floater_decay == 0
    cfg = train_config("l1+none", 700)
    assert cfg.camera_opt.enabled and cfg.losses.normal > 0 and cfg.losses.mask_bce > 0  # as the runtime trains
    with pytest.raises(ValueError, match="unknown candidate"):
        split("huber+none")


def _run(cand, scene, seed, psnr, d):
    return {"candidate": cand, "scene": scene, "seed": seed, "psnr": psnr, "d_abs_o": d, "ssim": 0.5, "d_abs": d,
            "surface_error_m": d, "surface_to_model_m": d, "model_to_surface_m": d, "train_s": 1.0}


def test_choice_is_the_lowest_object_error_within_the_psnr_tolerance():
    runs = []
    for seed in (100, 101):
        for scene in ("bunny", "table"):
            runs += [_run("pearson+none", scene, seed, 21.0, 0.020), _run("mse+none", scene, seed, 21.5, 0.010),
                     _run("l1+none", scene, seed, 21.15, 0.005),  # 0.35 dB below the best: not eligible
                     _run("hybrid+none", scene, seed, 21.3, 0.008)]
        runs.append(_run("l1+none", "mirror-like", seed, 30.0, 0.001))  # a specular scene does not choose
    ch = D.choose_default(runs)
    assert ch["best_psnr_candidate"] == "mse+none" and ch["best_psnr"] == pytest.approx(21.5)
    assert set(ch["eligible"]) == {"mse+none", "hybrid+none"}
    assert ch["default"] == "hybrid+none"


def test_mean_and_paired_intervals_are_t_intervals():
    vals = [0.01, 0.014, 0.009, 0.02]
    mean, ci = D._mean_ci(vals)
    lo, hi = stats.t.interval(0.95, len(vals) - 1, loc=np.mean(vals), scale=stats.sem(vals))
    assert mean == pytest.approx(np.mean(vals)) and ci == pytest.approx([lo, hi])
    assert D._mean_ci([math.nan]) == (pytest.approx(math.nan, nan_ok=True), None)
    runs = [_run("a", "bunny", s, 0, x) for s, x in enumerate([0.010, 0.012, 0.008])]
    runs += [_run(BASELINE, "bunny", s, 0, x) for s, x in enumerate([0.030, 0.031, 0.029])]
    p = D.paired_diff(runs, "bunny", "a", BASELINE, "d_abs_o")
    d = np.array([-0.02, -0.019, -0.021])
    assert p["mean"] == pytest.approx(d.mean()) and p["n"] == 3 and p["excludes_zero"]
    assert p["ci95"] == pytest.approx(list(stats.t.interval(0.95, 2, loc=d.mean(), scale=stats.sem(d))))
    assert p["ratio"] == pytest.approx(0.010 / 0.030)


def test_must_reach_needs_half_and_an_interval_below_zero():
    runs = []
    for s in range(4):
        runs += [_run("hybrid+none", "bunny", s, 0, 0.010 + 0.001 * s), _run(BASELINE, "bunny", s, 0, 0.030),
                 _run("hybrid+none", "table", s, 0, 0.020), _run(BASELINE, "table", s, 0, 0.030 + 0.001 * s),
                 _run("hybrid+none", "mirror-like", s, 0, 0.05), _run(BASELINE, "mirror-like", s, 0, 0.04)]
    mr = D.must_reach(runs, "hybrid+none")
    assert mr["bunny"]["reached"] is True
    assert mr["table"]["reached"] is False  # 0.66 of the baseline: better, but not half
    assert mr["mirror-like"]["reached"] is None and mr["mirror-like"]["ratio"] > 1  # reported, not judged


def test_report_renders_the_issue_shape(tmp_path):
    runs = [_run(c, sc, s, 21.0 + 0.1 * i, 0.01 + 0.001 * i) for i, c in enumerate(CANDIDATES)
            for sc in ("bunny", "table", "mirror-like") for s in (100, 101)]
    rows = D.summarise(runs, "dev")
    assert len(rows) == 24
    for r in rows:
        assert {"loss", "regulariser", "scene", "psnr", "d_abs_o", "d_abs_o_ci95"} <= set(r)
    sec = {"seeds": [100, 101], "steps": 10, "heldout": 2, "image": "96x72", "sims": "v2", "minutes": 1.0,
           "commit": "0" * 40, "dirty": False, "command": "python -m bench.depthloss", "machine": "x",
           "paired": D.paired_section(runs, CANDIDATES)}
    doc = {"rows": rows, "dev": sec, "choice": D.choose_default(runs), "commit": "0" * 40}
    doc["default"] = doc["choice"]["default"]
    D.write_markdown(doc, tmp_path / "d.md")
    text = (tmp_path / "d.md").read_text()
    assert f"**Default: `{doc['default']}`**" in text and "bunny/mse+none-vs-pearson+none" in text
    D.write_plot(doc, tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 10_000


def _fake_task(seed: int, scene: str, candidate: str, steps: int, quick: bool, heldout: int, sims: str = "v2") -> dict:
    """A stand-in for run_task: hybrid+freespace has the lowest object error; seeded noise per (scene, seed)."""
    rng = np.random.default_rng([seed, CANDIDATES.index(candidate), D.SCENES.index(scene)])
    d = {"pearson+none": 0.030, "hybrid+freespace": 0.008}.get(candidate, 0.015) + 0.001 * rng.standard_normal()
    psnr = 21.0 + (0.5 if candidate == "mse+none" else 0.3) + 0.01 * rng.standard_normal()
    loss, reg = split(candidate)
    return {**_run(candidate, scene, seed, psnr, d), "loss": loss, "regulariser": reg}


def test_dev_then_test_write_the_issue_files(tmp_path, monkeypatch):
    """main(): dev chooses and writes depthloss_dev.*; test runs the choice against pearson+none and writes
    depthloss.json in the issue's shape with both splits' rows, the seeds and the commit."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(D, "RESULTS_DIR", tmp_path / "results")
    monkeypatch.setattr(D, "run_task", _fake_task)
    with pytest.raises(SystemExit) as exc:  # no dev choice yet
        D.main(["--split", "test", "--jobs", "1", "--seeds", "0", "1"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:  # a test seed cannot choose
        D.main(["--split", "dev", "--jobs", "1", "--seeds", "0"])
    assert exc.value.code == 2
    D.main(["--split", "dev", "--jobs", "1", "--seeds", "100", "101"])
    dev = json.loads((tmp_path / "results" / "depthloss_dev.json").read_text())
    assert dev["default"] == dev["choice"]["default"] == "hybrid+freespace"
    assert dev["seeds"] == [100, 101] and len(dev["rows"]) == len(CANDIDATES) * 3
    assert dev["dev"]["config"]["train"]["hybrid+freespace"]["losses"]["floater_decay"] > 0
    assert not (tmp_path / "results" / "depthloss.json").exists()
    D.main(["--split", "test", "--jobs", "1", "--seeds", "0", "1", "2"])
    doc = json.loads((tmp_path / "results" / "depthloss.json").read_text())
    assert set(doc) >= {"rows", "default", "seeds", "commit"} and doc["default"] == "hybrid+freespace"
    assert doc["seeds"] == [0, 1, 2, 100, 101] and doc["commit"] == doc["test"]["commit"]
    test_rows = [r for r in doc["rows"] if r["split"] == "test"]
    assert {r["candidate"] for r in test_rows} == {"hybrid+freespace", BASELINE} and len(test_rows) == 6
    assert len([r for r in doc["rows"] if r["split"] == "dev"]) == len(CANDIDATES) * 3
    for r in doc["rows"]:
        assert {"loss", "regulariser", "scene", "psnr", "d_abs_o", "d_abs_o_ci95"} <= set(r)
        lo, hi = r["d_abs_o_ci95"]
        assert lo < r["d_abs_o"] < hi
    assert doc["test"]["must_reach"]["bunny"]["reached"] is True
    text = (tmp_path / "results" / "depthloss.md").read_text()
    assert "## test seeds [0, 1, 2]" in text and "## dev seeds [100, 101]" in text and "bunny: ratio" in text


def test_the_runtime_default_is_the_measured_choice():
    """LossConfig's defaults are the candidate bench/results/depthloss_dev.json chose on the dev seeds."""
    doc = json.loads((D.RESULTS_DIR / "depthloss_dev.json").read_text())
    assert set(doc) >= {"rows", "default", "seeds", "commit", "choice"}
    assert all(s >= 100 for s in doc["dev"]["seeds"]) and doc["choice"]["default"] == doc["default"]
    default = LossConfig()
    chosen = candidate_losses(doc["default"])
    assert (default.depth_mode, default.depth_term_weight(), default.floater_decay) == (
        chosen.depth_mode, chosen.depth_term_weight(), chosen.floater_decay)
