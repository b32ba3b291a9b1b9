"""Kortex latency on loopback: client <-> twin request/response round trip and 1 kHz cyclic feedback.

The twin runs in a subprocess (its own interpreter, like a controller on another box). Figures:
``rtt_ms_median`` / ``rtt_ms_p99`` of sequential GetArmState calls through the full client (framing,
messageId matching, protobuf) and the twin; the baseline is a bare asyncio TCP echo of the same
record bytes to the same subprocess, so ``rtt_ratio_vs_echo`` is the protocol stack's overhead.
``cyclic_hz`` / ``missed_deadlines``: BaseCyclic RefreshFeedback over UDP at 1 kHz.

    python -m bench.kortex [--quick]     # writes bench/results/kortex.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "kortex.json"

_TWIN = r"""
import asyncio, sys
from nbs_edge.sims.kortex_server import KortexTwinServer

async def echo(reader, writer):
    while data := await reader.read(65536):
        writer.write(data)

async def main(port, echo_port):
    await asyncio.start_server(echo, "127.0.0.1", echo_port)
    async with KortexTwinServer("127.0.0.1", port):
        print("ready", flush=True)
        await asyncio.Event().wait()

asyncio.run(main(int(sys.argv[1]), int(sys.argv[2])))
"""


def _free_port_pair() -> int:
    """A TCP port P with P and P+1 (UDP) free right now."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port >= 65534:
            continue
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.0.1", port + 1))
            with socket.socket() as s2:
                s2.bind(("127.0.0.1", port + 2))
            return port
        except OSError:
            continue
    raise RuntimeError("no free port pair on 127.0.0.1")


async def _echo_rtts(port: int, record: bytes, n: int) -> list[float]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        writer.write(record)
        got = 0
        while got < len(record):
            got += len(await reader.read(65536))
        out.append((time.perf_counter() - t0) * 1e3)
    writer.close()
    return out


async def _measure(port: int, user: str, password: str, n_rtt: int, cyclic_s: float) -> dict:
    from rich.progress import Progress

    from nbs_edge.drivers.kinova.client import KortexClient
    from nbs_edge.drivers.kinova.codec import UID, FrameHeader, FrameType, KortexFrame, encode_tcp

    client = KortexClient("127.0.0.1", port)
    await client.connect(user, password)
    rtts: list[float] = []
    with Progress(transient=True) as progress:
        task = progress.add_task("kortex round trips", total=n_rtt)
        for _ in range(20):  # warm-up
            await client.get_arm_state()
        for i in range(n_rtt):
            t0 = time.perf_counter()
            await client.get_arm_state()
            rtts.append((time.perf_counter() - t0) * 1e3)
            if i % 50 == 0:
                progress.update(task, completed=i)
    record = encode_tcp(KortexFrame(FrameHeader.for_uid(FrameType.REQUEST, UID.GetArmState, message_id=1)))
    echo = await _echo_rtts(port + 2, record, n_rtt)

    assert client.udp is not None
    client.udp.start_cyclic(1000.0, lambda fb: None)
    await asyncio.sleep(cyclic_s)
    client.udp.stop_cyclic()
    stats = client.udp.stats
    await client.close()
    return {
        "rtt_ms_median": float(np.median(rtts)),
        "rtt_ms_p99": float(np.percentile(rtts, 99)),
        "cyclic_hz": stats.rate_hz,
        "missed_deadlines": stats.missed_deadlines,
        "cyclic_target_hz": 1000.0,
        "cyclic_sent": stats.sent,
        "cyclic_cycles": stats.sent + stats.skipped,
        "cyclic_received": stats.received,
        "cyclic_seconds": cyclic_s,
        "rtt_samples": n_rtt,
        "echo_rtt_ms_median": float(np.median(echo)),
        "echo_rtt_ms_p99": float(np.percentile(echo, 99)),
        "rtt_ratio_vs_echo": float(np.median(rtts) / np.median(echo)),
        "keepalives_sent": client.stats.keepalives_sent,
        "_rtts": rtts,
    }


def _plot(rtts: list[float], result: dict) -> Path:
    """Histogram of the round trips with median and p99 (bench/results/kortex_rtt.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(rtts, bins=np.logspace(np.log10(max(min(rtts), 1e-3)), np.log10(max(rtts)), 60))
    ax.set_xscale("log")
    for key, style in (("rtt_ms_median", "-"), ("rtt_ms_p99", "--")):
        ax.axvline(result[key], color="k", linestyle=style, label=f"{key[7:]} {result[key]:.3f} ms")
    ax.set_xlabel("GetArmState round trip, client <-> twin on loopback (ms)")
    ax.set_ylabel("requests")
    ax.set_title(f"Kortex RTT; cyclic {result['cyclic_hz']:.0f} Hz of 1 kHz, "
                 f"{result['missed_deadlines']} missed deadlines")
    ax.legend()
    fig.tight_layout()
    path = RESULTS.with_name("kortex_rtt.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer samples (about 5 s)")
    args = parser.parse_args(argv)
    n_rtt, cyclic_s = (500, 2.0) if args.quick else (5000, 10.0)

    port = _free_port_pair()
    user, password = "bench-" + secrets.token_hex(3), secrets.token_urlsafe(12)
    env = {**os.environ, "NBS_KORTEX_TWIN_USERNAME": user, "NBS_KORTEX_TWIN_PASSWORD": password}
    twin = subprocess.Popen([sys.executable, "-c", _TWIN, str(port), str(port + 2)], env=env,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert twin.stdout is not None
        line = twin.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"kortex twin did not start (exit {twin.poll()})")
        result = asyncio.run(_measure(port, user, password, n_rtt, cyclic_s))
    finally:
        twin.terminate()
        twin.wait(10)
    rtts = result.pop("_rtts")
    result["quick"] = args.quick
    _plot(rtts, result)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(RESULTS)
    print(f"kortex rtt: median {result['rtt_ms_median']:.3f} ms, p99 {result['rtt_ms_p99']:.3f} ms "
          f"({result['rtt_ratio_vs_echo']:.1f}x a bare TCP echo: median {result['echo_rtt_ms_median']:.3f} ms)")
    print(f"kortex cyclic: {result['cyclic_hz']:.1f} Hz of 1000 Hz target, {result['missed_deadlines']} missed "
          f"deadlines of {result['cyclic_cycles']} cycles ({result['cyclic_sent']} sent) over {cyclic_s:.0f} s")
    print(f"wrote {RESULTS} and {RESULTS.with_name('kortex_rtt.png')}")
    return result


if __name__ == "__main__":
    main()
