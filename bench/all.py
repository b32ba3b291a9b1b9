"""`python -m bench.all [--quick]`: every benchmark in turn (each in its own process), one summary line each.

The long quality benchmarks (fewshot, nbv) run only without --quick when ``--with-quality`` is given:
they take 45-60 minutes each on the project's 2-core machine.
"""

from __future__ import annotations

import subprocess
import sys
import time

SPEED = ["raster", "train", "fisher", "ik", "sims", "priors", "kortex", "runtime"]
QUALITY = ["fewshot", "nbv"]


def main() -> None:
    args = sys.argv[1:]
    quick = "--quick" in args
    names = SPEED + (QUALITY if ("--with-quality" in args or quick) else [])
    failed = []
    for name in names:
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", f"bench.{name}"] + (["--quick"] if quick else [])
        print(f"=== {' '.join(cmd[1:])}", flush=True)
        rc = subprocess.call(cmd)
        print(f"=== bench.{name}: exit {rc} in {time.perf_counter() - t0:.1f} s", flush=True)
        if rc != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
        raise SystemExit(1)


if __name__ == "__main__":
    main()
