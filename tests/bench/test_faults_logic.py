"""The fault matrix's bookkeeping (bench/faults_logic.py, faults_tally.py, faults_harness.py): loss arithmetic,
held / broke decisions, the stop order, the independent tally against the mcap library's own chunk index,
and the results document's schema. The matrix itself is a benchmark (`python -m bench.faults`), not a test."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from bench.faults_harness import CASES, Case, run_case
from bench.faults_logic import (
    FaultRow,
    Recorded,
    lost_messages,
    lost_touches,
    lost_views,
    stopped_first,
    summary,
)
from bench.faults_tally import read_file, tally


def _rec(messages=None, views=None, touches=None) -> Recorded:
    return Recorded(messages=messages, views=views, touches=touches)


# --------------------------------------------------------------------------- losses


def test_messages_are_lost_per_file_and_new_files_never_make_up_for_them():
    before = _rec({"session.mcap": 50})
    assert lost_messages(before, _rec({"session.mcap": 50, "session.resume-1.mcap": 20})) == 0
    # 3 lost from the original file: 30 new ones in the continuation do not hide them
    assert lost_messages(before, _rec({"session.mcap": 47, "session.resume-1.mcap": 30})) == 3
    assert lost_messages(before, _rec({"session.resume-1.mcap": 80})) == 50  # the file vanished
    two = _rec({"a": 10, "b": 5})
    assert lost_messages(two, _rec({"a": 12, "b": 1})) == 4  # a's extra 2 do not offset b's 4
    assert lost_messages(_rec(None), _rec({"a": 1})) is None and lost_messages(two, _rec(None)) is None


def test_views_are_lost_by_name_not_by_count():
    before = _rec(views=["init-000", "init-001", "nbv-003"])
    assert lost_views(before, _rec(views=["init-000", "init-001", "nbv-003", "nbv-004"])) == 0
    # as many views after, but one recorded view was replaced by a new one: 1 lost
    assert lost_views(before, _rec(views=["init-000", "init-001", "nbv-009"])) == 1
    assert lost_views(before, _rec(views=[])) == 3
    assert lost_views(_rec(views=None), _rec(views=[])) is None


def test_touches_lost_clamp_at_zero():
    assert lost_touches(_rec(touches=4), _rec(touches=2)) == 2
    assert lost_touches(_rec(touches=4), _rec(touches=9)) == 0
    assert lost_touches(_rec(touches=None), _rec(touches=1)) is None


# --------------------------------------------------------------------------- held / broke


def _good_row(**kw) -> FaultRow:
    row = FaultRow("f", "x", exit_code=1, expected_exit=(1,), arm_stopped_first=True, arm_required=True,
                   before=_rec({"s": 10}, ["v1"], 0), after=_rec({"s": 12}, ["v1", "v2"], 0), checks={"c": True})
    for k, v in kw.items():
        setattr(row, k, v)
    return row


def test_a_row_holds_only_when_every_condition_holds():
    assert _good_row().held and _good_row().broke_because() == []
    cases = {
        "exit 0, expected 1": _good_row(exit_code=0),
        "arm not stopped first": _good_row(arm_stopped_first=False),
        "arm stop not seen": _good_row(arm_stopped_first=None),
        "2 messages lost": _good_row(after=_rec({"s": 8}, ["v1"], 0)),
        "1 views lost": _good_row(after=_rec({"s": 12}, ["v2"], 0)),
        "1 touches lost": _good_row(before=_rec({"s": 10}, ["v1"], 1)),
        "check failed: c": _good_row(checks={"c": False}),
        "case failed: RuntimeError: boom": _good_row(error="RuntimeError: boom"),
    }
    for reason, row in cases.items():
        assert not row.held, reason
        assert reason in row.broke_because(), (reason, row.broke_because())


def test_not_applicable_fields_do_not_break_a_row():
    row = FaultRow("codec", "fuzz", checks={"only ProtocolError": True})  # no process, no arm, no recording
    assert row.held and row.lost_messages is None and row.lost_views is None
    assert FaultRow("x", "y", arm_stopped_first=None, arm_required=False).held
    assert not FaultRow("x", "y", expected_exit=(2,), exit_code=None).held  # an exit was expected, none seen


def test_several_expected_exit_codes():
    assert _good_row(expected_exit=(0, 1), exit_code=0).held
    assert "exit 3, expected 0 or 1" in _good_row(expected_exit=(0, 1), exit_code=3).broke_because()


def test_stop_order():
    after = ("writer.close", "arm.close")
    assert stopped_first(["arm.stop", "writer.close", "arm.stop", "arm.close"], "arm.stop", after) is True
    assert stopped_first(["writer.close", "arm.stop", "arm.close"], "arm.stop", after) is False
    assert stopped_first(["writer.close", "arm.close"], "arm.stop", after) is False  # closed, never stopped
    assert stopped_first([], "arm.stop", after) is None  # nothing happened: nothing to judge
    assert stopped_first(["arm.stop"], "arm.stop", after) is True


def test_summary_and_the_results_schema():
    rows = [_good_row(), _good_row(exit_code=0), FaultRow("codec", "fuzz")]
    assert summary(rows) == {"held": 2, "total": 3}
    doc = rows[1].to_json()
    for key, want in {"name": "f", "held": False, "exit_code": 0, "arm_stopped_first": True, "lost_messages": 0,
                      "lost_views": 0}.items():
        assert doc[key] == want, key
    json.dumps(doc)  # serialisable as it is


def test_run_case_turns_an_exception_into_a_broken_row_and_keeps_what_was_filled(tmp_path):
    def fn(row: FaultRow, ctx) -> None:
        row.exit_code = 0
        import logging

        logging.getLogger("nbs_edge.test").warning("seen by the case")
        raise RuntimeError("harness broke\nsecond line")

    row = run_case(Case("boom", "nothing", fn, quick=False, group="t"), tmp_path)
    assert not row.held and row.error == "RuntimeError: harness broke" and row.exit_code == 0
    assert row.seconds >= 0 and "seen by the case" in (tmp_path / "boom" / "log.txt").read_text()
    with pytest.raises(FileExistsError):  # every case gets a folder of its own
        run_case(Case("boom", "nothing", fn, quick=False, group="t"), tmp_path)


def test_every_registered_case_has_a_unique_name_and_the_quick_subset_is_a_subset():
    from bench.faults import load_cases, select

    cases = load_cases()
    names = [c.name for c in cases]
    assert len(names) == len(set(names)) == len(CASES) >= 30
    quick = select(cases, quick=True, only=None)
    assert 0 < len(quick) < len(cases) and {c.group for c in quick} >= {"resume", "storage", "recording",
                                                                         "kortex", "cli", "devices"}
    assert [c.name for c in select(cases, False, ["kill9"])] == [n for n in names if "kill9" in n]


# --------------------------------------------------------------------------- the independent tally


def test_tally_of_a_truncated_file_counts_the_chunks_the_mcap_library_indexes_before_the_cut(tmp_path):
    """read_file reads linearly; the reference is the chunk index of the *complete* file (mcap library)."""
    from nbs_edge.config import RecordingConfig
    from tests.recording.mcap_layouts import units
    from tests.recording.session_builder import build_session

    src = tmp_path / "full.mcap"
    build_session(src, n_views=8, cfg=RecordingConfig(chunk_size_bytes=8 * 1024))
    data = src.read_bytes()
    chunks = units(data)
    n, views, touches, clean = read_file(src)
    assert clean and n == sum(len(m) for _, _, m in chunks) and touches == 8 and views == []
    for start, end, _ in chunks[1:-1:2]:
        for cut in (start + 5, (start + end) // 2, end):
            path = tmp_path / "cut.mcap"
            path.write_bytes(data[:cut])
            want = sum(len(m) for s, e, m in chunks if e <= cut)
            got, _, _, clean = read_file(path)
            assert got == want and not clean, cut


def test_tally_reads_view_names_from_every_recording_of_a_folder(tmp_path):
    from nbs_edge.recording import SessionWriter

    folder = tmp_path / "s"
    folder.mkdir()
    for name, views in (("session.mcap", ["init-000", "init-001"]), ("session.resume-2.mcap", ["nbv-004"]),
                        ("session.resume-1.mcap", ["nbv-003"])):
        with SessionWriter(folder / name) as w:
            for i, v in enumerate(views):
                w.write_json("/views", {"seq": i, "name": v}, 1000 + i)
            w.write_json("/events", {"kind": "x"}, 5000)
    got = tally(folder)
    assert got.views == ["init-000", "init-001", "nbv-003", "nbv-004"]  # continuations in their order
    assert got.messages == {"session.mcap": 3, "session.resume-1.mcap": 2, "session.resume-2.mcap": 2}
    assert tally(tmp_path / "absent").messages == {} and Counter(got.views)["nbv-003"] == 1
