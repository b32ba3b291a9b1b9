"""bench.stale: the commit of each results shape, and current vs stale against this checkout's history."""

from __future__ import annotations

import json

import pytest

from bench import stale
from bench.common import git_commit


def test_the_commit_of_each_results_shape():
    assert stale.recorded_commit({"commit": "abc", "dirty": False}) == ("abc", False)
    assert stale.recorded_commit({"rows": [{"commit": "abc"}]}) == ("abc", False)
    assert stale.recorded_commit([{"git_commit": "abc-dirty"}]) == ("abc", True)
    assert stale.recorded_commit({"scenes": {}}) == (None, None)


def test_survey_marks_what_does_not_describe_head(tmp_path):
    head = git_commit()
    if head == "unknown":
        pytest.skip("not a git checkout")
    (tmp_path / "current.json").write_text(json.dumps({"commit": head, "dirty": False}))
    (tmp_path / "dirty.json").write_text(json.dumps([{"commit": head, "dirty": True}]))
    (tmp_path / "old.json").write_text(json.dumps({"figure": 1.0}))
    (tmp_path / "stranger.json").write_text(json.dumps({"commit": "0" * 40}))
    (tmp_path / "broken.json").write_text("{")
    rows = {r["file"]: r["stale"] for r in stale.survey(tmp_path)}
    assert rows["current.json"] is None
    assert rows["dirty.json"] == "made with local changes"
    assert rows["old.json"] == "no commit recorded"
    assert "not an ancestor of HEAD" in rows["stranger.json"]
    assert rows["broken.json"].startswith("not JSON")
    md = stale.index_markdown(stale.survey(tmp_path))
    assert "| current.json |" in md and md.count("STALE") == 4
