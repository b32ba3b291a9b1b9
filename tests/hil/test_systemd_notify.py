"""A run under a fake systemd: READY after the devices are up, WATCHDOG while healthy, STATUS lines,
STOPPING at the end; and a training step stuck past the watchdog interval stops the WATCHDOG pings."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

from nbs_edge.splat.trainer import Trainer
from nbs_edge.supervisor.notify import SystemdNotifier
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config

WATCHDOG_S = 0.6


class FakeSystemd:
    """Receives sd_notify datagrams in a thread: (monotonic time, message)."""

    def __init__(self, path: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.got.append((time.monotonic(), self.sock.recv(4096).decode()))
            except TimeoutError:
                continue

    def close(self) -> list[tuple[float, str]]:
        time.sleep(0.2)
        self._stop.set()
        self._thread.join(2)
        self.sock.close()
        return self.got


def _run(tmp_path, cfg, monkeypatch=None):
    fake = FakeSystemd(str(tmp_path / "notify.sock"))
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock"),
                                "WATCHDOG_USEC": str(int(WATCHDOG_S * 1e6))})
    outcome = asyncio.run(Supervisor(cfg, tmp_path / "s", progress=False, notifier=notifier).run())
    return outcome, fake.close()


def test_ready_watchdog_status_and_stopping(tmp_path):
    outcome, got = _run(tmp_path, tiny_config(supervisor={"views_to_add": 1}, train={"steps": 120}))
    assert outcome.exit_code == 0, outcome.reason
    msgs = [m for _, m in got]
    assert msgs[0].startswith("READY=1")
    assert msgs[-1].startswith("STOPPING=1") and "completed" in msgs[-1]
    assert sum(m == "WATCHDOG=1" for m in msgs) >= 3
    status = [m for m in msgs if m.startswith("STATUS=step ")]
    assert status and "views" in status[-1] and "sel" in status[-1]
    ready_at = got[0][0]
    assert all(t >= ready_at for t, m in got if m == "WATCHDOG=1")


def test_a_stuck_training_step_stops_the_watchdog(tmp_path, monkeypatch):
    block_s, at_step = 2.0, 30
    real_step = Trainer.step
    window: dict[str, float] = {}

    def step(self):
        if self.step_count == at_step and "start" not in window:
            window["start"] = time.monotonic()
            time.sleep(block_s)  # a step that hangs (a deadlocked kernel, a stuck device call)
            window["end"] = time.monotonic()
        return real_step(self)

    monkeypatch.setattr(Trainer, "step", step)
    outcome, got = _run(tmp_path, tiny_config(supervisor={"views_to_add": 1}, train={"steps": 80}))
    assert outcome.exit_code == 0, outcome.reason
    pings = [t for t, m in got if m == "WATCHDOG=1"]
    assert [t for t in pings if t < window["start"]], "no pings before the stuck step"
    # after half a watchdog interval inside the stuck step (plus one health tick and delivery slack on a
    # loaded host), nothing until it ends: systemd would restart us. Broken, ~7 pings would land here.
    silent = [t for t in pings if window["start"] + WATCHDOG_S / 2 + WATCHDOG_S / 3 + 0.1 < t < window["end"]]
    assert not silent, silent
    assert [t for t in pings if t > window["end"]], "pings resume once training moves again"
