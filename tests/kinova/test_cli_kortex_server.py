"""`nbs-edge sim kortex-server --port P` serves TCP P and UDP P+1 on 127.0.0.1 until stopped."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from nbs_edge.drivers.kinova.client import KortexClient
from nbs_edge.drivers.kinova.proto import pb
from tests.kinova.conftest import PASSWORD, USER, run


def _free_port() -> int:
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
    raise RuntimeError("no free port pair")


def test_cli_serves_until_stopped():
    port = _free_port()
    env = {**os.environ, "NBS_KORTEX_TWIN_USERNAME": USER, "NBS_KORTEX_TWIN_PASSWORD": PASSWORD}
    cmd = [sys.executable, "-c", "from nbs_edge.cli.app import main; main()", "sim", "kortex-server",
           "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert f"127.0.0.1:{port} (TCP) and {port + 1} (UDP)" in line, line

        async def scenario():
            client = KortexClient("127.0.0.1", port)
            await client.connect(USER, PASSWORD, udp=True)
            assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
            assert client.udp is not None and client.udp.session_id != 0
            await client.close()

        run(scenario())
        assert proc.poll() is None  # still serving
    finally:
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        proc.wait(10)
        assert time.monotonic() - t0 < 10
        proc.stderr.close()
