"""bench.nbv_oracle: the per-(scene, seed) summary against a brute-force reading of the runs; dev seeds only."""

from __future__ import annotations

import statistics

import pytest

from bench.nbv_oracle import STRATEGIES, main, summarise, write_markdown
from nbs_edge.errors import ConfigError


def _runs(psnr: list[float], picks: dict[str, int]) -> list[dict]:
    scores = {m: [float(-abs(j - p)) for j in range(len(psnr))] for m, p in picks.items()}  # peaked at the pick
    strategies = {m: {"scores": scores[m], "best": p} for m, p in picks.items()}
    return [{"scene": "bunny", "seed": 100, "j": j, "psnr": v, "strategies": strategies if j == 0 else {}}
            for j, v in enumerate(psnr)]


def test_summary_matches_brute_force(tmp_path):
    psnr = [20.0, 21.5, 19.0, 22.0, 20.5]
    picks = {"fisher-depth": 2, "fisher-rgb": 3, "fisher-combined": 0, "farthest": 1}
    (row,) = summarise(_runs(psnr, picks), len(psnr))
    mean = statistics.fmean(psnr)
    assert row["spread_db"] == pytest.approx(3.0)
    assert row["oracle_db"] == pytest.approx(22.0 - mean)
    for m, p in picks.items():
        assert row[m]["pick_db"] == pytest.approx(psnr[p] - mean)
        assert row[m]["rank"] == sorted(psnr, reverse=True).index(psnr[p]) + 1
    assert row["fisher-rgb"]["rank"] == 1 and row["fisher-depth"]["rank"] == 5
    assert row["farthest"]["tau"] is None and -1.0 <= row["fisher-depth"]["tau"] <= 1.0
    doc = {"rows": [row], "seeds": [100], "width": 96, "height": 72, "steps": 600, "heldout": 34, "candidates": 5,
           "commit": None, "command": "python -m bench.nbv_oracle"}
    write_markdown(doc, tmp_path / "o.md")
    text = (tmp_path / "o.md").read_text()
    assert "STALE" in text and all(m in text for m in STRATEGIES)


def test_incomplete_offer_is_left_out():
    runs = _runs([20.0, 21.0, 22.0], {m: 0 for m in STRATEGIES})
    assert summarise(runs[:2], 3) == []


def test_test_seeds_are_refused():
    with pytest.raises(ConfigError, match="seed"):
        main(["--seeds", "0"])
