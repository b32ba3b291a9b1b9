"""A disk that really fills during a run (issue 18 items 2 and 3), run inside a private mount namespace:

    unshare -rm python -m bench.faults_diskfull ROOT

mounts a 64 MiB tmpfs on ROOT, starts a tiny run on it, fills the disk to the last page as selection
round 0 starts, then tries a resume on the full disk, frees the space and resumes again. Prints one JSON
line (the row's fields) for bench/faults_storage.py. The tmpfs vanishes with the namespace.
"""

from __future__ import annotations

import errno
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.faults_harness import RunProbe, inject_before_round, supervise
from bench.faults_logic import Recorded
from bench.faults_tally import recordings, tally
from tests.hil.conftest import tiny_config

SIZE = "64m"
FILL_STEPS = (1 << 20, 4096, 1)


def fill_disk(path: Path) -> int:
    """Write ``path`` until the file system has no byte left; returns the bytes written."""
    written = 0
    with open(path, "wb", buffering=0) as f:
        for block in FILL_STEPS:
            data = bytes(block)
            while True:
                try:
                    f.write(data)
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
                    break
                written += block
    return written


def _recorded(r: Recorded) -> dict[str, Any]:
    return {"messages": r.messages, "views": r.views, "touches": r.touches}


def main(root: Path) -> dict[str, Any]:
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SIZE}", "tmpfs", str(root)], check=True)
    out, filler = root / "s", root / "filler"
    densify = {"warmup_steps": 30, "every": 30, "max_gaussians": 5000}  # the session estimate fits the tmpfs
    cfg = tiny_config(train={"steps": 120, "checkpoint_every": 20, "densify": densify},
                      supervisor={"select_every": 40, "views_to_add": 2}, recording={"free_space_margin_mb": 1})
    probe, at_fill = RunProbe(), {}

    async def fill(sup: Any) -> None:
        at_fill["written_bytes"] = fill_disk(filler)
        at_fill["recorded"] = tally(out)  # what is on the disk when it is full

    _, outcome = supervise(cfg, out, probe.hook, inject_before_round(probe, fill))
    leftovers = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.name.endswith((".tmp", ".part")))
    _, on_full = supervise(cfg, out, resume=True)  # still full: must fail without blocking later resumes
    filler.unlink(missing_ok=True)
    _, freed = supervise(cfg, out, resume=True)
    after = tally(out)
    views = after.views or []
    reason = outcome.reason
    return {
        "exit_code": outcome.exit_code, "arm_stopped_first": probe.arm_stopped_first(), "detail": reason[:300],
        "before": _recorded(at_fill.get("recorded", Recorded(messages={}, views=[], touches=0))),
        "after": _recorded(after),
        "checks": {"typed: StorageFullError / disk full": "StorageFullError" in reason or "disk full" in reason,
                   "names the path and the bytes": str(out) in reason and "bytes" in reason,
                   "no temporary file left": not leftovers,
                   "a resume on the full disk fails cleanly": on_full.exit_code == 1,
                   "the resume once space is freed completes": freed.exit_code == 0,
                   "5 views, each once": len(views) == len(set(views)) == 5},
        "extra": {"filled_bytes": at_fill.get("written_bytes"), "temporary_files_left": leftovers,
                  "order": probe.order, "resume_on_full_disk": on_full.reason[:200],
                  "recordings": [p.name for p in recordings(out)],
                  "messages_handed_to_the_writer_at_fill": (probe.at_fault.total_messages
                                                            if probe.at_fault else None)},
    }


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]))))
