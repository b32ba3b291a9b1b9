"""sd_notify over a fake $NOTIFY_SOCKET: the datagrams systemd would receive."""

from __future__ import annotations

import os
import socket

from nbs_edge.supervisor.notify import SystemdNotifier


def _listener(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    return s


def test_messages_reach_the_socket_in_order(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = _listener(path)
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
    assert n.enabled and n.watchdog_s == 4.0
    assert n.ready("devices up") and n.watchdog() and n.status("step 5") and n.stopping("completed")
    got = [sock.recv(4096).decode() for _ in range(4)]
    assert got == ["READY=1\nSTATUS=devices up", "WATCHDOG=1", "STATUS=step 5", "STOPPING=1\nSTATUS=completed"]
    n.close()
    sock.close()


def test_abstract_namespace_socket():
    name = f"nbs-edge-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    n = SystemdNotifier({"NOTIFY_SOCKET": "@" + name})
    assert n.ready()
    assert sock.recv(64) == b"READY=1"
    sock.close()


def test_outside_systemd_nothing_is_sent_and_nothing_fails(tmp_path):
    n = SystemdNotifier({})
    assert not n.enabled and n.watchdog_s is None and not n.ready() and not n.watchdog()
    gone = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert gone.enabled and not gone.ready()  # a failed send is reported, never raised
    assert not gone.watchdog()


def test_watchdog_for_another_pid_is_not_ours():
    assert SystemdNotifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}).watchdog_s is None
    assert SystemdNotifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_s == 1.0
