"""Damaged recordings (issue 18 item 4) and truncated ones: `record info` must report the damage, `record
recover` must keep every message the independent ``mcap`` library still reads, and any valid MCAP layout
must be recovered in full. The references are tests/recording/mcap_layouts.py's (the ``mcap`` library only).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from bench.faults_harness import CaseContext, case, cli
from bench.faults_logic import FaultRow, Recorded

SESSION_VIEWS, CHUNK_BYTES = 12, 12 * 1024  # a session in many small chunks (as tests/recording does)


def _session(ctx: CaseContext) -> tuple[Path, bytes]:
    from nbs_edge.config import RecordingConfig
    from tests.recording.session_builder import build_session

    src = ctx.work / "src.mcap"
    build_session(src, n_views=SESSION_VIEWS, cfg=RecordingConfig(chunk_size_bytes=CHUNK_BYTES))
    return src, src.read_bytes()


def _info_and_recover(row: FaultRow, bad: Path, reference: Counter, pristine: Counter, damaged_kind: str) -> None:
    """Run `record info` and `record recover` on ``bad``; fill the row against ``reference`` (what the
    ``mcap`` library still reads of it)."""
    from tests.recording.mcap_layouts import library_messages

    fixed = bad.with_name("fixed.mcap")
    files_before = sorted(p.name for p in bad.parent.iterdir())
    info_rc, info = cli("record", "info", str(bad))
    rc, out = cli("record", "recover", str(bad), str(fixed))
    got = library_messages(fixed) if rc == 0 else Counter()
    row.exit_code, row.expected_exit = rc, (0,)
    row.before = Recorded(messages={bad.name: sum(reference.values())})
    row.after = Recorded(messages={bad.name: sum((reference & got).values())})
    status = next((ln.split("status:", 1)[1].strip() for ln in info.splitlines() if "status:" in ln), "")
    row.checks = {"info runs": info_rc == 0,
                  f"info says {damaged_kind}": damaged_kind in status and not status.startswith("complete"),
                  "nothing invented": not got - pristine,
                  "no .part left": sorted(p.name for p in bad.parent.iterdir()) == sorted([*files_before, fixed.name])}
    row.detail = f"info: {status[:120]}; recover: {out.strip().splitlines()[-1][:160] if out.strip() else rc}"
    row.extra.update(pristine_messages=sum(pristine.values()), destroyed_by_the_damage=sum((pristine - reference).values()))


def _damaged(ctx: CaseContext, at_fraction: float, replace: int | None, n: int) -> tuple[Path, Counter, Counter]:
    """Damage the middle chunk's bytes of a finished session: flip (``replace`` None) or overwrite ``n`` bytes."""
    from mcap.opcode import Opcode

    from tests.recording.mcap_layouts import library_messages, readable_chunks, records, units

    src, data = _session(ctx)
    chunks = [(s, e) for op, s, e in records(data) if op == Opcode.CHUNK]
    s, e = chunks[len(chunks) // 2]
    at = s + int((e - s) * at_fraction)
    repl = bytes([data[at] ^ 0xFF]) if replace is None else bytes([replace]) * n
    damaged = data[:at] + repl + data[at + len(repl):]
    bad = ctx.work / "bad" / "bad.mcap"
    bad.parent.mkdir()
    bad.write_bytes(damaged)
    return bad, readable_chunks(damaged, units(data)), library_messages(src)


@case("mcap-flipped-byte", "one byte flipped in the middle of a mid-file chunk of a finished session",
      quick=True, group="recording")
def mcap_flipped_byte(row: FaultRow, ctx: CaseContext) -> None:
    bad, reference, pristine = _damaged(ctx, 0.5, None, 1)
    _info_and_recover(row, bad, reference, pristine, "CORRUPT")


@case("mcap-zeroed-4k", "4 KiB zeroed from the middle of a mid-file chunk of a finished session", group="recording")
def mcap_zeroed_4k(row: FaultRow, ctx: CaseContext) -> None:
    bad, reference, pristine = _damaged(ctx, 0.3, 0, 4096)
    _info_and_recover(row, bad, reference, pristine, "CORRUPT")


@case("mcap-footer-truncated", "a finished session cut 30 bytes before its end (only the footer missing)",
      group="recording")
def mcap_footer_truncated(row: FaultRow, ctx: CaseContext) -> None:
    from tests.recording.mcap_layouts import library_messages

    src, data = _session(ctx)
    bad = ctx.work / "bad" / "cut.mcap"
    bad.parent.mkdir()
    bad.write_bytes(data[:-30])
    pristine = library_messages(src)
    _info_and_recover(row, bad, pristine, pristine, "TRUNCATED")
    _, info = cli("record", "info", str(bad))
    row.checks["reports 0 messages lost, not bytes"] = "0 messages lost" in info


@case("mcap-truncated-offsets", "a finished session cut at 16 offsets (chunk starts, middles, ends, the summary)",
      quick=True, group="recording")
def mcap_truncated_offsets(row: FaultRow, ctx: CaseContext) -> None:
    from tests.recording.mcap_layouts import library_messages, units

    src, data = _session(ctx)
    pristine_units = units(data)
    pristine = library_messages(src)
    cuts: set[int] = {40}
    for start, end, _ in pristine_units[1::2]:
        cuts |= {start + 10, (start + end) // 2, end}
    cuts = set(sorted(cuts)[:15]) | {len(data) - 30}
    before = after = 0
    per_cut, codes = [], []
    for cut in sorted(cuts):
        bad, fixed = ctx.work / f"cut{cut}.mcap", ctx.work / f"fixed{cut}.mcap"
        bad.write_bytes(data[:cut])
        reference = Counter(k for s, e, msgs in pristine_units if e <= cut for k in msgs)
        rc, _ = cli("record", "recover", str(bad), str(fixed))
        codes.append(rc)
        got = library_messages(fixed) if rc == 0 else Counter()
        before, after = before + sum(reference.values()), after + sum((reference & got).values())
        per_cut.append((cut, sum(reference.values()), sum(got.values())))
        if got - pristine:
            row.checks["nothing invented"] = False
    row.exit_code, row.expected_exit = next((c for c in codes if c != 0), 0), (0,)  # the first failing recover
    row.before, row.after = Recorded(messages={"cuts": before}), Recorded(messages={"cuts": after})
    row.checks.setdefault("nothing invented", True)
    row.detail = "cut offset: readable -> recovered: " + ", ".join(f"{c}: {r}->{g}" for c, r, g in per_cut)
    row.extra["cuts"] = len(per_cut)


@case("mcap-any-layout", "files of the reference mcap writer in each of its 11 layouts (unchunked, no indexes, "
      "no summary, ...)", group="recording")
def mcap_any_layout(row: FaultRow, ctx: CaseContext) -> None:
    from tests.recording.mcap_layouts import LAYOUTS, library_messages, write_reference

    before = after = 0
    short, codes = [], []
    for layout in LAYOUTS:
        src, fixed = ctx.work / f"{layout}.mcap", ctx.work / f"{layout}.fixed.mcap"
        write_reference(src, layout)
        want = library_messages(src)
        info_rc, info = cli("record", "info", str(src))
        rc, _ = cli("record", "recover", str(src), str(fixed))
        got = library_messages(fixed) if rc == 0 else Counter()
        codes += [info_rc, rc]
        before, after = before + sum(want.values()), after + sum((want & got).values())
        damaged = any(w in info for w in ("CORRUPT", "TRUNCATED"))
        if rc != 0 or info_rc != 0 or damaged or got != want:
            short.append(f"{layout} (info rc {info_rc}{', says damaged' if damaged else ''}, recover rc {rc}, "
                         f"{sum(got.values())}/{sum(want.values())})")
    row.exit_code, row.expected_exit = next((c for c in codes if c != 0), 0), (0,)  # the first failing command
    row.before, row.after = Recorded(messages={"layouts": before}), Recorded(messages={"layouts": after})
    row.checks = {"every layout read as valid and recovered in full": not short}
    row.detail = "; ".join(short) or f"{len(LAYOUTS)} layouts, {after} messages"
