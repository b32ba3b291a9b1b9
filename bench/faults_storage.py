"""Storage faults (issue 18 item 3): a disk that really fills mid-run (a tmpfs in a private mount namespace,
bench/faults_diskfull.py), then a resume on the full disk and one after space is freed."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

from bench.common import REPO
from bench.faults_harness import CaseContext, RunProbe, case, fill_from_probe, supervise
from bench.faults_logic import FaultRow, Recorded
from bench.faults_tally import tally
from tests.hil.conftest import tiny_config
from tests.hil.test_signals_and_kills import ENV


@case("disk-full-mid-run", "the run folder's 64 MiB tmpfs filled to the last page as selection round 0 starts; "
      "a resume on the full disk, then one after the space is freed", quick=True, group="storage")
def disk_full_mid_run(row: FaultRow, ctx: CaseContext) -> None:
    row.expected_exit, row.arm_required = (1,), True
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-rm", "true"]).returncode != 0:
        raise RuntimeError("needs user and mount namespaces (unshare -rm) for a real full disk")
    mnt = ctx.work / "mnt"
    mnt.mkdir()
    res = subprocess.run(["unshare", "-rm", sys.executable, "-m", "bench.faults_diskfull", str(mnt)], cwd=REPO,
                         capture_output=True, text=True, timeout=600, env=ENV)
    (ctx.work / "namespace.log").write_text(res.stderr)
    if res.returncode != 0 or not res.stdout.strip():
        raise RuntimeError(f"the namespace run failed (rc {res.returncode}): {res.stderr.strip()[-300:]}")
    got = json.loads(res.stdout.strip().splitlines()[-1])
    row.exit_code, row.arm_stopped_first, row.detail = got["exit_code"], got["arm_stopped_first"], got["detail"]
    row.before, row.after = Recorded(**got["before"]), Recorded(**got["after"])
    row.checks, row.extra = got["checks"], got["extra"]


@case("low-disk-at-start", "recording.free_space_margin_mb = 1e7 (10 TB): too little disk for the session",
      quick=True, group="storage")
def low_disk_at_start(row: FaultRow, ctx: CaseContext) -> None:
    cfg = tiny_config(recording={"free_space_margin_mb": 1e7})
    probe = RunProbe()
    probe.order.append("fault")
    probe.at_fault = Recorded(messages={}, views=[], touches=0)
    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook)
    fill_from_probe(row, probe, out, outcome)
    row.after = tally(out)
    row.expected_exit = (1,)
    row.arm_stopped_first = None if sup.rig is None else row.arm_stopped_first  # refused before the rig existed
    row.checks = {"typed StorageFullError with the bytes": "StorageFullError" in outcome.reason
                  and "bytes" in outcome.reason,
                  "refused before the rig was built": sup.rig is None,
                  "no recording started": not (out / "session.mcap").exists()}
