"""The Kortex twin as a server on a shared machine: credentials unless --insecure, login rate limiting,
sessionless and over-cap connections closed, back-pressure with bounded memory, and UDP floods that
cannot push out a live cyclic session."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import struct
import tracemalloc

import pytest
from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.drivers.kinova.client import KortexClient, KortexError
from nbs_edge.drivers.kinova.codec import (
    MAGIC,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    SubError,
    TcpDeframer,
    decode_frame,
    encode_frame,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.sims.kortex_guard import LoginLimiter, UdpPeers
from nbs_edge.sims.kortex_server import KortexTwinServer, KortexTwinThread
from nbs_edge.sims.kortex_twin_arm import TwinArm
from tests.drivers.driver_test_utils import wait_until
from tests.kinova.conftest import PASSWORD, USER, request_bytes, run, twin_and_client


def _login(user: str, password: str, message_id: int) -> bytes:
    info = pb.CreateSessionInfo(username=user, password=password, session_inactivity_timeout=60000,
                                connection_inactivity_timeout=2000)
    return request_bytes(UID.CreateSession, info.SerializeToString(), message_id=message_id)


async def _replies(reader: asyncio.StreamReader, n: int, timeout: float = 5.0) -> list[KortexFrame]:
    deframer, frames = TcpDeframer(), []
    while len(frames) < n:
        chunk = await asyncio.wait_for(reader.read(65536), timeout)
        if not chunk:
            break
        frames += [decode_frame(f, check_uid=False) for f in deframer.feed(chunk) if isinstance(f, bytes)]
    return frames


async def _closed_by_peer(reader: asyncio.StreamReader, timeout: float) -> bool:
    try:
        while await asyncio.wait_for(reader.read(65536), timeout):
            pass
    except TimeoutError:
        return False
    except ConnectionError:
        return True
    return True


# --------------------------------------------------------------------------- credentials


def test_standalone_twin_refuses_to_start_without_credentials(monkeypatch):
    monkeypatch.delenv("NBS_KORTEX_TWIN_USERNAME", raising=False)
    monkeypatch.delenv("NBS_KORTEX_TWIN_PASSWORD", raising=False)
    res = CliRunner().invoke(app, ["sim", "kortex-server", "--port", "0"])
    assert res.exit_code == 2 and "--insecure" in res.output and "NBS_KORTEX_TWIN_PASSWORD" in res.output


def test_insecure_twin_accepts_any_login_even_with_an_env_user(kin, monkeypatch):
    monkeypatch.setenv("NBS_KORTEX_TWIN_USERNAME", "someone")
    monkeypatch.delenv("NBS_KORTEX_TWIN_PASSWORD", raising=False)

    async def scenario():
        async with KortexTwinServer(port=0, insecure=True, arm=TwinArm(kin)) as twin:
            client = KortexClient("127.0.0.1", twin.port)
            await client.connect("anyone", "anything", udp=False)
            await client.close()

    run(scenario())


def test_in_process_twin_thread_with_throwaway_credentials(kin):
    """What the runtime's kortex_twin backend does: a KortexTwinThread with credentials made for the run."""
    thread = KortexTwinThread(host="127.0.0.1", port=0, username="nbs-1a2b", password="tmp-pw", arm=TwinArm(kin))
    server = thread.start()
    try:
        async def scenario():
            client = KortexClient("127.0.0.1", server.port, udp_port=server.udp_port)
            await client.connect("nbs-1a2b", "tmp-pw", udp=True)
            assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
            await client.close()
            with pytest.raises(KortexError, match="INVALID_PASSWORD"):
                await KortexClient("127.0.0.1", server.port).connect("nbs-1a2b", "guess", udp=False)

        run(scenario())
    finally:
        thread.stop()


# --------------------------------------------------------------------------- login rate limit


def test_login_limiter_doubles_the_lockout_and_forgets_on_success():
    now = [0.0]
    lim = LoginLimiter(free_failures=3, base_delay_s=1.0, max_delay_s=4.0, clock=lambda: now[0])
    for _ in range(2):
        assert lim.allow("h")
        lim.failed("h")
    assert lim.locked_for("h") == 0
    assert lim.allow("h")
    lim.failed("h")  # third failure: locked 1 s
    assert lim.locked_for("h") == 1.0 and not lim.allow("h") and lim.allow("other")
    for expected in (2.0, 4.0, 4.0):  # doubling, capped
        now[0] += 10
        assert lim.allow("h")
        lim.failed("h")
        assert lim.locked_for("h") == expected
    now[0] += 10
    lim.succeeded("h")
    assert lim.allow("h") and lim.locked_for("h") == 0


def test_wrong_passwords_are_rate_limited_per_host(kin):
    async def scenario():
        limiter = LoginLimiter(free_failures=3, base_delay_s=0.4, max_delay_s=5.0)
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin),
                                    login_limiter=limiter) as twin:
            reader, writer = await asyncio.open_connection("127.0.0.1", twin.port)
            writer.write(b"".join(_login(USER, f"guess{i}", i + 1) for i in range(50)))  # a pipelined guessing run
            replies = await _replies(reader, 50)
            assert len(replies) == 50 and all(r.header.sub_error_code == SubError.INVALID_PASSWORD for r in replies)
            assert limiter.checked == 3 and limiter.refused_locked == 47  # only 3 passwords were compared
            assert b"too many failed logins" in replies[-1].payload
            writer.write(_login(USER, PASSWORD, 60))  # even the right password waits out the lock-out
            (locked,) = await _replies(reader, 1)
            assert locked.header.sub_error_code == SubError.INVALID_PASSWORD
            # another host is not locked out
            r2, w2 = await asyncio.open_connection("127.0.0.1", twin.port, local_addr=("127.0.0.2", 0))
            w2.write(_login(USER, PASSWORD, 1))
            (ok,) = await _replies(r2, 1)
            assert ok.header.sub_error_code == 0 and ok.header.session_id != 0
            await wait_until(lambda: limiter.locked_for("127.0.0.1") == 0, 3, "the lock-out to end")
            writer.write(_login(USER, PASSWORD, 61))
            (ok,) = await _replies(reader, 1)
            assert ok.header.sub_error_code == 0
            for w in (writer, w2):
                w.close()

    run(scenario())


# --------------------------------------------------------------------------- connections


def test_default_limits():
    twin = KortexTwinServer()
    assert twin.sessionless_timeout_s == 10.0 and twin.max_in_flight == 64 and twin._udp_conns.capacity == 64


def test_connections_without_a_session_are_closed(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin),
                                    sessionless_timeout_s=0.3) as twin:
            idle_r, _idle_w = await asyncio.open_connection("127.0.0.1", twin.port)  # says nothing at all
            assert await _closed_by_peer(idle_r, 2.0)
            # a client with a session stays connected past the timeout (its keep-alives flow)
            client = KortexClient("127.0.0.1", twin.port)
            await client.connect(USER, PASSWORD, udp=False)
            await asyncio.sleep(0.6)
            assert client.connected and await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
            await client.close()
            # a session closed by CloseSession: the connection goes the same way
            r, w = await asyncio.open_connection("127.0.0.1", twin.port)
            w.write(_login(USER, PASSWORD, 1) + request_bytes(UID.CloseSession, message_id=2))
            assert len(await _replies(r, 2)) == 2
            assert await _closed_by_peer(r, 2.0)

    run(scenario())


def test_an_over_cap_length_field_closes_the_connection(kin):
    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            for length in (0xFFFFFFFF, twin.max_frame + 1):
                r, w = await asyncio.open_connection("127.0.0.1", twin.port)
                w.write(_login(USER, PASSWORD, 1))
                assert len(await _replies(r, 1)) == 1
                w.write(MAGIC + struct.pack(">I", length) + b"\x00" * 64)
                assert await _closed_by_peer(r, 2.0), length
            # the twin itself is fine
            client = KortexClient("127.0.0.1", twin.port)
            await client.connect(USER, PASSWORD, udp=False)
            await client.close()

    run(scenario())


def test_unread_pipelined_replies_keep_memory_bounded(kin):
    """30k pipelined RPCs whose replies are never read: back-pressure holds the twin to a bounded queue while
    the connection lasts, and nothing of it is kept after close (before: 13 MB held, 4.4 MB kept)."""
    n = 30_000

    async def scenario():
        async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm(kin)) as twin:
            loop = asyncio.get_running_loop()
            data = _login(USER, PASSWORD, 1) + b"".join(request_bytes(UID.GetArmState, message_id=(i % 60000) + 2)
                                                         for i in range(n))
            gc.collect()
            tracemalloc.start()
            try:
                base = tracemalloc.get_traced_memory()[0]
                s = socket.create_connection(("127.0.0.1", twin.port))
                s.setblocking(False)
                with contextlib.suppress(TimeoutError):  # the twin stopped reading: back-pressure reached us
                    await asyncio.wait_for(loop.sock_sendall(s, data), 10)
                await asyncio.sleep(0.5)
                held = tracemalloc.get_traced_memory()[0] - base
                s.close()
                await wait_until(lambda: not twin._conns, 5, "the connection to go")
                await asyncio.sleep(0.1)
                gc.collect()
                kept = tracemalloc.get_traced_memory()[0] - base
            finally:
                tracemalloc.stop()
            assert held < 4e6, f"{held / 1e6:.1f} MB held while the replies went unread"
            assert kept < 1e6, f"{kept / 1e6:.1f} MB kept after close"
            assert len(twin.received) <= 4096 and len(twin._tasks) == 1  # only the watchdog is left

    run(scenario(), timeout=60)


# --------------------------------------------------------------------------- UDP peers


def test_udp_peer_table_evicts_idle_peers_never_live_sessions():
    now = [100.0]
    live: set[str] = set()
    rx: dict[str, float] = {}
    peers: UdpPeers[str] = UdpPeers(3, 2.0, lambda p: p in live, lambda p: rx[p], clock=lambda: now[0])

    def add(name: str, t: float, session: bool) -> str | None:
        rx[name] = t
        if session:
            live.add(name)
        return peers.admit(name, lambda: name)

    add("a", 99.9, True)
    add("b", 99.0, False)
    add("c", 99.5, True)
    assert add("d", 100.0, False) == "d" and peers.get("b") is None  # the sessionless one goes first
    assert add("e", 100.0, False) == "e" and peers.get("d") is None  # ... even when it was just heard from
    live.add("e")
    assert add("f", 100.0, False) is None and peers.refused == 1  # all live and recent: the newcomer waits
    now[0] = 101.8  # "c" (last heard 99.5) is now idle for 2.3 s
    assert add("g", 101.8, False) == "g" and peers.get("c") is None and peers.get("a") is not None


def test_a_udp_flood_does_not_drop_a_live_cyclic_session(kin):
    async def scenario():
        async with twin_and_client(udp=True) as (twin, client):
            udp = client.udp
            udp.start_cyclic(200.0, lambda fb: None)
            await wait_until(lambda: udp.stats.received >= 10, 5, "first feedback")
            flood = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
            probe = encode_frame(KortexFrame(FrameHeader.for_uid(FrameType.REQUEST, UID.RefreshFeedback,
                                                                 message_id=1)))
            try:
                for _ in range(3):
                    for s in flood:
                        s.sendto(probe, ("127.0.0.1", twin.udp_port))
                    await asyncio.sleep(0.05)
                before = udp.stats.received
                await wait_until(lambda: udp.stats.received >= before + 20, 5, "feedback after the flood")
            finally:
                for s in flood:
                    s.close()
            assert udp.stats.session_losses == 0 and udp.stats.invalid_session_replies == 0
            assert len(twin._udp_conns) <= 64 and twin._udp_conns.evicted >= 130
            udp.stop_cyclic()
            # a newcomer still gets in (it evicts a sessionless flood peer)
            late = KortexClient("127.0.0.1", twin.port, udp_port=twin.udp_port)
            await late.connect(USER, PASSWORD, udp=True)
            assert late.udp.session_id != 0
            await late.close()

    run(scenario())
