"""The full bench.touch protocol's parts: the offline touch on the twin's gel (against the box's known top), the
statistics against scipy and hand-computed values, the touch.json shape (issue 13's "Figures"), stale marking,
the seed / parameter rules, and the top-quartile fraction and probe pose of touch.evaluation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from bench.common import git_commit
from bench.touch import check_seeds, main, nan_to_none, parse_param, read_document, result_document
from bench.touch_run import OfflineTactile, TouchSizes, offline_touch
from bench.touch_stats import (
    SUMMARY_KEYS,
    must_reach,
    no_touch_notes,
    paired,
    paired_all,
    summarise,
    write_markdown,
)
from nbs_edge.errors import ConfigError
from nbs_edge.sims.world import SimWorld
from nbs_edge.touch.candidates import TouchCandidate, TouchPlanner
from nbs_edge.touch.evaluation import PROBE_DISTANCE_M, probe_camera, probe_pose, top_quartile_fraction
from tests.sims.conftest import kinematics
from tests.touch.test_guarded_twin import TOP, XY, box_scene, cfg_for_touch


def box_candidate(surface_z: float):
    cfg = cfg_for_touch()
    world = SimWorld(cfg, box_scene(cfg))
    pl = TouchPlanner.from_config(cfg, kinematics())
    p, n = np.array([XY[0], XY[1], surface_z]), np.array([0.0, 0.0, 1.0])
    contact, standoff, end = pl.poses(p, n, 0.0)
    cand = TouchCandidate(0, p, n, contact, standoff, end, None, True, "ok", pl.clearance_pose(p, n, 0.0))
    return cfg, world, cand


def test_offline_touch_finds_the_box_top_and_presses_like_the_guarded_touch():
    cfg, world, cand = box_candidate(TOP - 0.004)  # the model thinks the top is 4 mm lower than it is
    out = offline_touch(OfflineTactile(world, cfg), cand, cfg.touch)
    assert out.status == "contact"
    # first contact 4 mm before the expected surface, seen once the gel is deformed past the contact threshold
    assert out.contact_travel_m == pytest.approx(-0.004 + cfg.touch.contact_threshold, abs=2.5e-4)
    m = out.measurement
    assert abs(np.median(m.contact_points_base[:, 2]) - TOP) < 5e-4
    gel_tip = m.T_base_sensor[2, 3] - cfg.touch.gel_radius_m
    assert TOP - gel_tip == pytest.approx(cfg.touch.press_m, abs=6e-4)  # pressed touch.press_m past first contact


def test_offline_touch_out_of_reach_and_inside_the_object():
    cfg, world, cand = box_candidate(TOP + 0.035)
    assert offline_touch(OfflineTactile(world, cfg), cand, cfg.touch).status == "no_contact"
    cfg, world, cand = box_candidate(TOP - 0.09)  # even the clearance pose is inside the box
    assert offline_touch(OfflineTactile(world, cfg), cand, cfg.touch).status == "early_contact"


def runs_of(values: dict[str, list[float]], scene: str = "mirror-like") -> list[dict]:
    out = []
    for method, ds in values.items():
        for seed, d in enumerate(ds):
            rounds = [] if method == "none" else [{"candidates": 3, "attempts": ["contact"], "chosen": 0}]
            out.append({"scene": scene, "seed": seed, "method": method, "d_abs_o": d, "psnr": 20 - 100 * d,
                        "surface_err_m": d / 2, "top_quartile_frac": math.nan if method == "none" else 0.1 * seed,
                        "touches": len(rounds), "rounds": rounds})
    return out


def test_summary_paired_differences_and_must_reach_by_hand():
    runs = runs_of({"none": [0.05, 0.06, 0.07], "random-touch": [0.04, 0.05, 0.075], "fisher-touch": [0.03, 0.05, 0.06]})
    s = summarise(runs)["mirror-like"]
    assert set(s) == {"none", "random-touch", "fisher-touch"}
    assert set(s["none"]) == {*SUMMARY_KEYS, "d_abs_o_std"}
    assert s["none"]["d_abs_o"] == pytest.approx(0.06) and s["none"]["d_abs_o_std"] == pytest.approx(np.std([.05, .06, .07]))
    assert math.isnan(s["none"]["top_quartile_frac"]) and s["fisher-touch"]["top_quartile_frac"] == pytest.approx(0.1)
    p = paired(runs, "mirror-like", "fisher-touch", "none", "d_abs_o")
    d = np.array([-0.02, -0.01, -0.01])
    ref = stats.ttest_rel([0.03, 0.05, 0.06], [0.05, 0.06, 0.07]).confidence_interval(0.95)
    assert p["mean"] == pytest.approx(d.mean()) and p["ci95"] == pytest.approx([ref.low, ref.high])
    assert p["better"] == 3 and p["n"] == 3 and not p["excludes_zero"]  # CI [-27.7, +1.0] mm holds 0
    assert paired(runs, "mirror-like", "fisher-touch", "random-touch", "psnr")["better"] == 2
    checks = must_reach(paired_all(runs))
    assert checks["mirror-like: fisher-touch reduces D-ABS-O vs none in every seed"]["met"]
    assert not checks["mirror-like: random-touch reduces D-ABS-O vs none in every seed"]["met"]  # seed 2 is worse


def test_markdown_of_a_document(tmp_path):
    runs = runs_of({"none": [0.05, 0.06], "random-touch": [0.04, 0.05], "fisher-touch": [0.03, 0.05]})
    pairs = paired_all(runs)
    doc = {"scenes": summarise(runs), "seeds": [0, 1], "touches": 10, "commit": "abc", "paired": pairs,
           "must_reach": must_reach(pairs), "sizes": {}, "command": "python -m bench.touch"}
    write_markdown(doc, tmp_path / "t.md")
    text = (tmp_path / "t.md").read_text()
    assert "| fisher-touch | 40.00 +- 10.00 |" in text and "fisher-touch-vs-none, d_abs_o" in text


def test_seed_splits_and_parameters():
    check_seeds("test", [0, 4])
    with pytest.raises(ConfigError, match="not in the test split"):
        check_seeds("test", [100])
    with pytest.raises(ConfigError, match="dev split"):
        check_seeds("dev", [3])
    assert parse_param("train.losses.touch_depth=10") == ("train.losses.touch_depth", 10)
    assert parse_param("touch.press_m=0.002") == ("touch.press_m", 0.002)
    with pytest.raises(SystemExit) as exc:
        main(["--split", "test", "--param", "train.losses.touch_depth=3"])
    assert exc.value.code == 2


def test_paired_ci_matches_scipy_on_random_differences():
    rng = np.random.default_rng(7)
    a, b = rng.normal(0.05, 0.01, 6), rng.normal(0.055, 0.01, 6)
    runs = [{"scene": "bunny", "seed": s, "method": m, "d_abs_o": float(v)}
            for m, vals in (("fisher-touch", a), ("random-touch", b)) for s, v in enumerate(vals)]
    p = paired(runs, "bunny", "fisher-touch", "random-touch", "d_abs_o")
    ref = stats.ttest_rel(a, b)
    assert p["ci95"] == pytest.approx([ref.confidence_interval(0.95).low, ref.confidence_interval(0.95).high])
    assert p["excludes_zero"] is bool(ref.pvalue < 0.05)
    runs.append({"scene": "bunny", "seed": 9, "method": "fisher-touch", "d_abs_o": 0.0})  # unpaired: left out
    runs[0]["d_abs_o"] = math.nan  # not finite: left out
    assert paired(runs, "bunny", "fisher-touch", "random-touch", "d_abs_o")["seeds"] == [1, 2, 3, 4, 5]


def records_of(runs: list[dict]) -> list[dict]:
    recs = []
    for scene, seed in dict.fromkeys((r["scene"], r["seed"]) for r in runs):
        rs = [r | {"touch_uv": [[1.5, 2.5]]} for r in runs if r["scene"] == scene and r["seed"] == seed]
        recs.append({"key": f"{scene}/s{seed}", "seconds": 1.0, "result": {
            "scene": scene, "seed": seed, "runs": rs, "error_map": {"view": "heldout-0", "map": [[0.01, None]]},
            "pre_touch": {"d_abs_o": 0.08, "psnr": 19.0, "surface_err_m": 0.02}}})
    return recs


def test_touch_json_has_the_issue_shape(tmp_path):
    runs = runs_of({"none": [0.05, 0.06], "random-touch": [0.04, 0.05], "fisher-touch": [0.03, 0.05]})
    runs += runs_of({"none": [0.02, 0.03], "random-touch": [0.02, 0.02], "fisher-touch": [0.01, 0.02]}, "bunny")
    meta = {"commit": "abc123", "dirty": False, "command": "python -m bench.touch", "split": "test"}
    doc, maps = result_document(records_of(runs), [0, 1], TouchSizes(touches=10), meta)
    assert {"scenes", "seeds", "touches", "commit"} <= set(doc)
    assert doc["seeds"] == [0, 1] and doc["touches"] == 10 and doc["commit"] == "abc123"
    assert set(doc["scenes"]) == {"mirror-like", "bunny"}
    for methods in doc["scenes"].values():
        assert set(methods) == {"none", "random-touch", "fisher-touch"}
        for v in methods.values():
            assert set(v) == {"d_abs_o", "d_abs_o_std", "psnr", "surface_err_m", "top_quartile_frac"}
    assert doc["scenes"]["bunny"]["fisher-touch"]["d_abs_o"] == pytest.approx(0.015)
    assert maps["bunny"]["touch_uv"]["fisher-touch"] == [[1.5, 2.5]] and maps["bunny"]["seed"] == 0
    path = tmp_path / "touch.json"
    path.write_text(json.dumps(nan_to_none(doc), allow_nan=False))  # strict JSON: the none rows' NaN as null
    assert json.loads(path.read_text())["scenes"]["bunny"]["none"]["top_quartile_frac"] is None
    back = read_document(path)
    assert math.isnan(back["scenes"]["bunny"]["none"]["top_quartile_frac"])
    main(["--report", str(path)])  # re-renders the Markdown from the file
    assert "| fisher-touch | 15.00 +- 5.00 |" in path.with_suffix(".md").read_text()


def test_markdown_marks_a_stale_document(tmp_path):
    runs = runs_of({"none": [0.05, 0.06], "fisher-touch": [0.03, 0.05]})
    pairs = paired_all(runs)
    base = {"scenes": summarise(runs), "seeds": [0, 1], "touches": 10, "paired": pairs, "sizes": {}}
    for commit, dirty, stale in (("0" * 40, False, True), (git_commit(), True, True)):
        write_markdown({**base, "commit": commit, "dirty": dirty}, tmp_path / "t.md")
        assert ("**STALE" in (tmp_path / "t.md").read_text()) is stale


def test_rounds_without_a_touch_are_explained():
    runs = [{"scene": "mirror-like", "seed": 0, "method": "fisher-touch", "touches": 0, "rounds": [
        {"candidates": 0, "attempts": [], "surface_points": 16, "surface_below_table": 12},
        {"candidates": 0, "attempts": [], "surface_points": 10, "surface_below_table": 10},
        {"candidates": 4, "attempts": ["no_contact", "early_contact"]}]}]
    notes = no_touch_notes(runs, "mirror-like")
    assert notes[0] == ("2 rounds had no reachable candidate: the model's object surface had 26 points over those "
                        "rounds, 22 of them below the table plane")
    assert notes[1] == "1 rounds made no touch: every attempt was early_contact, no_contact"
    assert no_touch_notes(runs, "bunny") == []


def test_test_seeds_outside_the_split_exit_2():
    for argv in (["--split", "test", "--seeds", "100"], ["--split", "dev", "--seeds", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2


def test_top_quartile_fraction_by_hand():
    ref = np.arange(1.0, 9.0)  # q75 = 6.25
    assert top_quartile_fraction(np.array([7.0, 6.0, 9.0, math.nan]), ref) == pytest.approx(2 / 3)
    assert top_quartile_fraction(np.array([7.0]), np.append(ref, math.nan)) == 1.0
    assert math.isnan(top_quartile_fraction(np.array([math.nan]), ref))
    assert math.isnan(top_quartile_fraction(np.array([1.0]), np.array([math.nan])))


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.3, -0.5, 0.2)])
def test_probe_sees_its_point_at_the_centre_along_the_normal(normal):
    point = np.array([0.5, 0.1, 0.05])
    T = probe_pose(point, np.array(normal))
    n = np.asarray(normal) / np.linalg.norm(normal)
    assert T[:3, 3] == pytest.approx(point + PROBE_DISTANCE_M * n)
    cam_pt = np.linalg.inv(T) @ np.append(point, 1.0)
    assert cam_pt[:2] == pytest.approx([0.0, 0.0], abs=1e-12) and cam_pt[2] == pytest.approx(PROBE_DISTANCE_M)
    cam = probe_camera()
    assert (cam.width, cam.height) == (32, 32)
