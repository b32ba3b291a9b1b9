"""A wire-exact Kortex twin: asyncio server on 127.0.0.1, TCP port P (services) and UDP P+1 (BaseCyclic).

It speaks the bytes of KORTEX.md through the same codec as the client and is backed by the Gen3
kinematics (:mod:`nbs_edge.sims.kortex_twin_arm`). Twin choices where the robot is **unconfirmed**:

- a call before CreateSession gets ERROR_PROTOCOL_SERVER + INVALID_SESSION (12); wrong credentials
  get + INVALID_PASSWORD (15);
- garbage Frame -> 1+8 (messageId 0), garbage payload -> 1+13, unknown service -> 1+4, unknown
  function -> 1+5, headerVersion != 1 -> 1+9, a frame type other than REQUEST -> 1+10;
- a new action pre-empts the running one (ACTION_ABORT for the old); Stop/StopAction abort with
  ACTION_ABORT; e-stop aborts with ROBOT_IN_EMERGENCY_STOP and latches until ClearFaults;
- silence past connection_inactivity_timeout, or a dropped connection, stops the motions that
  session started; past session_inactivity_timeout the session is closed.

Fault injection (:class:`TwinFaults`, mutable while running): a connection dropped mid-move, delayed
or reversed replies, error replies, an arm fault during a move, a stalled action notification.
Credentials come from the constructor (CLI options / env); with none configured the twin accepts
any non-empty user and password and says so in its log (the standalone CLI refuses to start that
way unless ``--insecure``).

Hardening (it is also a test server people run on shared machines): wrong logins lock the host out
with a doubling delay (:class:`~nbs_edge.sims.kortex_guard.LoginLimiter`); a TCP connection without a
session for ``sessionless_timeout_s`` (10 s) is closed, and so is one announcing a record over the
length cap; at most ``max_in_flight`` requests per connection are answered at once and no more is
read while the peer leaves replies unread (back-pressure), a peer with more than
``max_write_buffer`` bytes of unread replies is dropped; at most ``max_udp_peers`` UDP peers are
kept, evicting idle ones but never a live cyclic session; the request history kept for tests is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nbs_edge.drivers.kinova.codec import (
    DEFAULT_MAX_FRAME,
    FUNCTIONS,
    UID,
    ErrorCode,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexFrameTooLong,
    KortexProtocolError,
    SubError,
    TcpDeframer,
    decode_frame,
    encode_frame,
    parse_message,
    tcp_record,
)
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.sims.kortex_guard import LoginLimiter, UdpPeers
from nbs_edge.sims.kortex_twin_arm import (
    HOME_DEG,
    RETRACT_DEG,
    ZERO_DEG,
    TwinArm,
    deg_to_rad_wrapped,
    pose_deg_to_matrix,
)

log = logging.getLogger("nbs_edge.sims.kortex")

USERNAME_ENV = "NBS_KORTEX_TWIN_USERNAME"
PASSWORD_ENV = "NBS_KORTEX_TWIN_PASSWORD"
STORED_ACTIONS = {1: ("Home", HOME_DEG), 2: ("Retract", RETRACT_DEG), 3: ("Zero", ZERO_DEG)}


class TwinReply(Exception):
    """Raised by a handler: reply with these error codes."""

    def __init__(self, code: int, sub: int, text: str = "") -> None:
        super().__init__(text)
        self.code, self.sub, self.text = int(code), int(sub), text


@dataclass
class TwinFaults:
    """Fault injection switches; change them any time (also from another thread)."""

    drop_connection_after_s: float | None = None  # close the TCP connection this long after a move starts
    response_delay_s: dict[int, float] = field(default_factory=dict)  # UID -> delay before the reply
    reverse_batch: int = 0  # >1: hold replies until this many are waiting, then send them in reverse
    error_replies: dict[int, tuple[int, int]] = field(default_factory=dict)  # UID -> (errorCode, subErrorCode)
    arm_fault_after_s: float | None = None  # the arm faults this long into a move (ACTION_ABORT, IN_FAULT)
    stall_action_notifications: bool = False  # START is sent, END/ABORT never are
    ignore_uids: set[int] = field(default_factory=set)  # never answer these (a stalled reply)
    udp_session_lifetime_s: float | None = None  # UDP (cyclic) sessions expire this long after they open
    ignore_udp_create_session: bool = False  # UDP CreateSession goes unanswered (a session cannot re-open)


@dataclass
class _Session:
    session_id: int
    conn_timeout_s: float
    session_timeout_s: float
    opened: float = field(default_factory=time.monotonic)


class _Connection:
    def __init__(self, server: KortexTwinServer, writer: asyncio.StreamWriter | None,
                 udp: tuple[asyncio.DatagramTransport, Any] | None = None, host: str = "") -> None:
        self.server = server
        self.writer = writer
        self.udp = udp
        self.host = host  # the peer's address, for login rate limiting
        self.session: _Session | None = None
        self.last_rx = time.monotonic()
        self.sessionless_since: float | None = time.monotonic()
        self.silence_stopped = False
        self.subscriptions: dict[int, int] = {}  # handle -> topic UID
        self.held: list[bytes] = []
        self.closed = False
        self.logging_in = False  # a UDP CreateSession is being answered
        self.slots = asyncio.Semaphore(server.max_in_flight)  # requests being answered at once (TCP)

    def send(self, frame: KortexFrame) -> None:
        if self.closed:
            return
        data = encode_frame(frame)
        if self.udp is not None:
            self.udp[0].sendto(data, self.udp[1])
        elif self.writer is not None and not self.writer.is_closing():
            if self.writer.transport.get_write_buffer_size() > self.server.max_write_buffer:
                log.warning("kortex twin: peer %s does not read its replies (%d B queued): closing it", self.host,
                            self.writer.transport.get_write_buffer_size())
                self.drop()
                return
            self.writer.write(tcp_record(data))

    def drop(self) -> None:
        self.closed = True
        if self.writer is not None:
            self.writer.transport.abort()


class _History(list):
    """A list that keeps only its newest ``cap`` items (the oldest half goes when it is full)."""

    def __init__(self, cap: int) -> None:
        super().__init__()
        self.cap = cap

    def append(self, item: Any) -> None:
        if len(self) >= self.cap:
            del self[: max(1, self.cap // 2)]
        super().append(item)


class KortexTwinServer:
    """The twin. ``await start()`` binds TCP ``port`` (0 = ephemeral) and UDP ``udp_port`` (default port+1)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, udp_port: int | None = None, *,
                 username: str | None = None, password: str | None = None, arm: TwinArm | None = None,
                 faults: TwinFaults | None = None, max_frame: int = DEFAULT_MAX_FRAME,
                 login_limiter: LoginLimiter | None = None, sessionless_timeout_s: float = 10.0,
                 max_in_flight: int = 64, max_write_buffer: int = 1 << 20, max_udp_peers: int = 64,
                 udp_idle_evict_s: float = 2.0, received_history: int = 4096, insecure: bool = False) -> None:
        """``insecure``: accept any non-empty user and password (also when credentials are configured)."""
        self.host = host
        self.port = port
        self.udp_port = udp_port
        self._username = username if username is not None else os.environ.get(USERNAME_ENV)
        self._password = password if password is not None else os.environ.get(PASSWORD_ENV)
        if insecure:
            self._username = self._password = None
        self.arm = arm or TwinArm()
        self.faults = faults or TwinFaults()
        self.max_frame = max_frame
        # (time, function name) of the latest requests, for tests (bounded: a flood must not grow it)
        self.received = _History(received_history)
        self.logins = login_limiter or LoginLimiter()
        self.sessionless_timeout_s = sessionless_timeout_s
        self.max_in_flight = max_in_flight
        self.max_write_buffer = max_write_buffer
        self.udp_create_sessions = 0  # CreateSession datagrams received (for tests)
        self._server: asyncio.AbstractServer | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._udp_conns: UdpPeers[_Connection] = UdpPeers(
            max_udp_peers, udp_idle_evict_s, lambda c: c.session is not None or c.logging_in, lambda c: c.last_rx)
        self._conns: set[_Connection] = set()
        self._tasks: set[asyncio.Task] = set()
        self._next_session = 0
        self._next_handle = 0
        self._next_action = 1000
        self._action_task: asyncio.Task | None = None
        self._state = pb.ARMSTATE_SERVOING_READY

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> KortexTwinServer:
        if self._username is None or self._password is None:
            log.warning("kortex twin: no credentials configured (%s/%s); accepting any non-empty ones",
                        USERNAME_ENV, PASSWORD_ENV)
        self._server = await asyncio.start_server(self._serve_tcp, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()
        udp_port = self.port + 1 if self.udp_port is None else self.udp_port
        self._udp, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self), local_addr=(self.host, udp_port))
        self.udp_port = self._udp.get_extra_info("sockname")[1]
        self._spawn(self._watchdog())
        log.info("kortex twin listening on %s:%d (TCP) and %d (UDP)", self.host, self.port, self.udp_port)
        return self

    async def stop(self) -> None:
        for conn in list(self._conns):
            conn.drop()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
        if self._udp is not None:
            self._udp.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def __aenter__(self) -> KortexTwinServer:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def serve_forever(self) -> None:
        await self.start()
        try:
            await asyncio.Event().wait()
        finally:
            await self.stop()

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    # ------------------------------------------------------------------ transport

    async def _serve_tcp(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        conn = _Connection(self, writer, host=str(peer[0]) if peer else "")
        self._conns.add(conn)
        deframer = TcpDeframer(self.max_frame)
        try:
            while not conn.closed:
                data = await reader.read(65536)
                if not data:
                    deframer.eof()
                    break
                for item in deframer.feed(data):
                    if isinstance(item, KortexFrameTooLong):
                        log.warning("kortex twin: %s: closing the connection", item)
                        conn.drop()
                        break
                    if isinstance(item, KortexProtocolError):
                        log.warning("kortex twin: %s", item)
                        continue
                    await conn.slots.acquire()  # at most max_in_flight requests answered at once
                    if conn.closed:
                        break
                    self._handle_bytes(conn, item)
                await writer.drain()  # back-pressure: read no more while the peer leaves our replies unread
        except (KortexProtocolError, ConnectionError) as exc:
            log.info("kortex twin: connection ended: %s", exc)
        finally:
            self._conns.discard(conn)
            conn.closed = True
            self._connection_lost(conn)
            with contextlib.suppress(Exception):
                writer.close()

    def _handle_bytes(self, conn: _Connection, data: bytes) -> None:
        """Answer one frame (holding one of the connection's slots, released when answered)."""
        conn.last_rx = time.monotonic()
        conn.silence_stopped = False
        if not self._answer_frame(conn, data):
            conn.slots.release()

    def _answer_frame(self, conn: _Connection, data: bytes) -> bool:
        """True when a dispatch task was started (it releases the slot)."""
        try:
            frame = decode_frame(data)
        except KortexProtocolError as exc:
            h = exc.header
            reply = FrameHeader(frame_type=FrameType.RESPONSE, message_id=h.message_id if h else 0,
                                session_id=conn.session.session_id if conn.session else 0,
                                service_id=h.service_id if h else 0, function_id=h.function_id if h else 0)
            self._send_error(conn, reply, ErrorCode.PROTOCOL_SERVER, exc.sub_error, str(exc))
            return False
        if frame.header.frame_type != FrameType.REQUEST:
            reply = FrameHeader.for_uid(FrameType.RESPONSE, frame.header.uid, message_id=frame.header.message_id)
            self._send_error(conn, reply, ErrorCode.PROTOCOL_SERVER, SubError.UNSUPPORTED_FRAME_TYPE,
                             f"frame type {frame.header.frame_type} not accepted")
            return False
        self._spawn(self._dispatch_in_slot(conn, frame))
        return True

    async def _dispatch_in_slot(self, conn: _Connection, frame: KortexFrame) -> None:
        try:
            await self._dispatch(conn, frame)
        finally:
            conn.slots.release()

    def _send_error(self, conn: _Connection, header: FrameHeader, code: int, sub: int, text: str) -> None:
        err = pb.Error(error_code=code, error_sub_code=sub, error_sub_string=text[:200])
        h = FrameHeader(**{**header.__dict__, "error_code": code, "sub_error_code": sub & 0xFFF})
        conn.send(KortexFrame(h, err.SerializeToString()))

    async def _dispatch(self, conn: _Connection, frame: KortexFrame) -> None:
        fn = FUNCTIONS[frame.header.uid]
        self.received.append((time.monotonic(), fn.name))
        faults = self.faults
        if fn.uid in faults.ignore_uids:
            return
        header = FrameHeader.for_uid(FrameType.RESPONSE, fn.uid, message_id=frame.header.message_id,
                                     device_id=frame.header.device_id)
        try:
            request = frame.parse(fn.request)
            if fn.uid in faults.error_replies:
                code, sub = faults.error_replies[fn.uid]
                raise TwinReply(code, sub, f"injected error for {fn.name}")
            if fn.uid != UID.CreateSession and conn.session is None:
                raise TwinReply(ErrorCode.PROTOCOL_SERVER, SubError.INVALID_SESSION, f"{fn.name} before CreateSession")
            handler = getattr(self, f"_on_{fn.name}", None)
            if handler is None:
                raise TwinReply(ErrorCode.PROTOCOL_SERVER, SubError.UNSUPPORTED_METHOD, f"{fn.name} not in the twin")
            response = await handler(conn, request, frame.header)
            delay = faults.response_delay_s.get(fn.uid, 0.0)
            if delay > 0:
                await asyncio.sleep(delay)
            sid = conn.session.session_id if conn.session else 0
            out = KortexFrame(FrameHeader(**{**header.__dict__, "session_id": sid}),
                              b"" if response is None else response.SerializeToString())
        except KortexProtocolError as exc:
            self._send_error(conn, header, ErrorCode.PROTOCOL_SERVER, exc.sub_error, str(exc))
            return
        except TwinReply as exc:
            sid = conn.session.session_id if conn.session else 0
            self._send_error(conn, FrameHeader(**{**header.__dict__, "session_id": sid}), exc.code, exc.sub, exc.text)
            return
        except Exception as exc:  # noqa: BLE001 - a twin bug becomes an INTERNAL error reply, and a log line
            log.exception("kortex twin: %s failed", fn.name)
            self._send_error(conn, header, ErrorCode.INTERNAL, SubError.METHOD_FAILED, f"{type(exc).__name__}: {exc}")
            return
        if faults.reverse_batch > 1 and fn.uid not in (UID.CreateSession, UID.KeepAlive, UID.CloseSession):
            conn.held.append(encode_frame(out))
            if len(conn.held) >= faults.reverse_batch:
                held, conn.held = conn.held[::-1], []
                for data in held:
                    if conn.writer is not None and not conn.closed:
                        conn.writer.write(tcp_record(data))
            return
        conn.send(out)

    # ------------------------------------------------------------------ sessions and watchdog

    async def _on_CreateSession(self, conn: _Connection, req: pb.CreateSessionInfo, _h) -> None:
        if not self.logins.allow(conn.host):
            raise TwinReply(ErrorCode.PROTOCOL_SERVER, SubError.INVALID_PASSWORD,
                            f"too many failed logins; retry in {self.logins.locked_for(conn.host):.1f} s")
        if not req.username or not req.password:
            self.logins.failed(conn.host)
            raise TwinReply(ErrorCode.PROTOCOL_SERVER, SubError.INVALID_PASSWORD, "empty user or password")
        if self._username is not None and (req.username != self._username or req.password != self._password):
            self.logins.failed(conn.host)
            log.warning("kortex twin: failed login from %s", conn.host or "?")
            raise TwinReply(ErrorCode.PROTOCOL_SERVER, SubError.INVALID_PASSWORD, "invalid user or password")
        self.logins.succeeded(conn.host)
        self._next_session = self._next_session % 0xFFFF + 1
        conn.session = _Session(self._next_session, (req.connection_inactivity_timeout or 2000) / 1000.0,
                                (req.session_inactivity_timeout or 60000) / 1000.0)
        return None

    async def _on_CloseSession(self, conn: _Connection, _req, _h) -> None:
        self._stop_motions_of(conn, SubError.NONE)
        conn.session = None

    async def _on_KeepAlive(self, conn: _Connection, _req, _h) -> None:
        return None

    def _connection_lost(self, conn: _Connection) -> None:
        self._stop_motions_of(conn, SubError.METHOD_FAILED)

    def _stop_motions_of(self, conn: _Connection, reason: int) -> None:
        m = self.arm.motion
        if conn.session is not None and m is not None and m.session_id == conn.session.session_id and self.arm.moving:
            self._abort_motion(reason)

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(0.02)
            now = time.monotonic()
            for conn in list(self._conns):
                if conn.session is not None:
                    conn.sessionless_since = None
                elif conn.sessionless_since is None:
                    conn.sessionless_since = now
                elif now - conn.sessionless_since > self.sessionless_timeout_s:
                    log.info("kortex twin: closing a connection from %s without a session for %.1f s",
                             conn.host or "?", now - conn.sessionless_since)
                    conn.drop()
            for conn in list(self._conns) + self._udp_conns.values():
                s = conn.session
                if s is None:
                    continue
                silence = now - conn.last_rx
                if silence > s.conn_timeout_s and not conn.silence_stopped:
                    conn.silence_stopped = True
                    log.info("kortex twin: session %d silent %.2f s: stopping its motions", s.session_id, silence)
                    self._stop_motions_of(conn, SubError.METHOD_FAILED)
                if silence > s.session_timeout_s:
                    log.info("kortex twin: session %d closed after %.2f s of inactivity", s.session_id, silence)
                    conn.session = None
            lifetime = self.faults.udp_session_lifetime_s
            if lifetime is not None:
                for conn in self._udp_conns.values():
                    if conn.session is not None and now - conn.session.opened > lifetime:
                        log.info("kortex twin: injected expiry of UDP session %d", conn.session.session_id)
                        conn.session = None

    def expire_cyclic_sessions(self) -> int:
        """Fault injection: close every UDP (cyclic) session now, as a controller's session timeout does.
        Later cyclic requests get INVALID_SESSION. Returns how many were closed."""
        closed = 0
        for conn in self._udp_conns.values():
            if conn.session is not None:
                conn.session = None
                closed += 1
        return closed

    # ------------------------------------------------------------------ notifications

    async def _subscribe(self, conn: _Connection, topic: int) -> pb.NotificationHandle:
        self._next_handle += 1
        conn.subscriptions[self._next_handle] = topic
        return pb.NotificationHandle(identifier=self._next_handle)

    async def _on_OnNotificationActionTopic(self, conn, _req, _h):
        return await self._subscribe(conn, UID.OnNotificationActionTopic)

    async def _on_OnNotificationArmStateTopic(self, conn, _req, _h):
        return await self._subscribe(conn, UID.OnNotificationArmStateTopic)

    async def _on_Unsubscribe(self, conn: _Connection, req: pb.NotificationHandle, _h) -> None:
        if conn.subscriptions.pop(req.identifier, None) is None:
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"no subscription {req.identifier}")

    def _publish(self, topic: int, message) -> None:
        payload = message.SerializeToString()
        for conn in list(self._conns):
            if conn.session is None:
                continue
            for handle, t in conn.subscriptions.items():
                if t == topic:
                    h = FrameHeader.for_uid(FrameType.NOTIFICATION, topic, message_id=handle & 0xFFFF,
                                            session_id=conn.session.session_id)
                    conn.send(KortexFrame(h, payload))

    def _stamp(self) -> pb.Timestamp:
        t = time.time()
        return pb.Timestamp(sec=int(t), usec=int((t % 1) * 1e6))

    def _action_event(self, event: int, action_id: int, action_type: int, abort: int = 0) -> None:
        if self.faults.stall_action_notifications and event != pb.ACTION_START:
            return
        self._publish(UID.OnNotificationActionTopic, pb.ActionNotification(
            action_event=event, handle=pb.ActionHandle(identifier=action_id, action_type=action_type),
            timestamp=self._stamp(), abort_details=abort))

    def _set_state(self, state: int) -> None:
        if state != self._state:
            self._state = state
            self._publish(UID.OnNotificationArmStateTopic,
                          pb.ArmStateNotification(active_state=state, timestamp=self._stamp()))

    # ------------------------------------------------------------------ motion

    def _check_can_move(self) -> None:
        if self.arm.estopped:
            raise TwinReply(ErrorCode.DEVICE, SubError.ROBOT_IN_EMERGENCY_STOP, "arm is e-stopped: ClearFaults first")
        if self.arm.in_fault:
            raise TwinReply(ErrorCode.DEVICE, SubError.ROBOT_IN_FAULT, "arm is in fault: ClearFaults first")

    def _start_motion(self, conn: _Connection, q_goal: np.ndarray, duration: float, action_type: int,
                      action_id: int | None = None) -> None:
        bad = self.arm.limit_violations(q_goal)
        if bad:
            raise TwinReply(ErrorCode.DEVICE, SubError.CONTROL_JOINT_POSITION_LIMIT,
                            f"joint(s) {bad} outside their limits")
        if self.arm.moving:
            self._abort_motion(SubError.NONE)
        if action_id is None:
            self._next_action += 1
            action_id = self._next_action
        motion = self.arm.start(q_goal, duration, conn.session.session_id, action_id)
        self._set_state(pb.ARMSTATE_SERVOING_PLAYING_SEQUENCE)
        self._action_event(pb.ACTION_START, action_id, action_type)
        self._action_task = self._spawn(self._run_motion(conn, motion, action_type))

    async def _run_motion(self, conn: _Connection, motion, action_type: int) -> None:
        faults = self.faults
        events: list[tuple[float, str]] = [(motion.duration, "end")]
        if faults.arm_fault_after_s is not None and faults.arm_fault_after_s < motion.duration:
            events.append((faults.arm_fault_after_s, "fault"))
        if faults.drop_connection_after_s is not None and faults.drop_connection_after_s < motion.duration:
            events.append((faults.drop_connection_after_s, "drop"))
        for at, what in sorted(events):
            await asyncio.sleep(max(0.0, motion.t_start + at - time.monotonic()))
            if self.arm.motion is not motion:
                return
            if what == "drop":
                log.info("kortex twin: injected connection drop mid-move")
                conn.drop()  # the read loop then stops this session's motion
                return
            if what == "fault":
                self.arm.halt()
                self.arm.in_fault = True
                self._set_state(pb.ARMSTATE_IN_FAULT)
                self._action_event(pb.ACTION_ABORT, motion.action_id, action_type, SubError.ROBOT_IN_FAULT)
                return
            self.arm.q()
            self._set_state(pb.ARMSTATE_SERVOING_READY)
            self._action_event(pb.ACTION_END, motion.action_id, action_type)
            return

    def _abort_motion(self, reason: int) -> None:
        m = self.arm.halt()
        if m is not None:
            self._action_event(pb.ACTION_ABORT, m.action_id, pb.REACH_JOINT_ANGLES, reason)
        if not (self.arm.in_fault or self.arm.estopped):
            self._set_state(pb.ARMSTATE_SERVOING_READY)

    def _joint_goal(self, angles: pb.JointAngles) -> np.ndarray:
        if len(angles.joint_angles) != 7:
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"expected 7 joint angles, got {len(angles.joint_angles)}")
        deg = np.zeros(7)
        seen = set()
        for ja in angles.joint_angles:
            if ja.joint_identifier > 6 or ja.joint_identifier in seen or not np.isfinite(ja.value):
                raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"bad joint angle {ja.joint_identifier}")
            seen.add(ja.joint_identifier)
            deg[ja.joint_identifier] = ja.value
        return deg_to_rad_wrapped(deg)

    async def _on_ExecuteAction(self, conn: _Connection, req: pb.Action, _h) -> None:
        self._check_can_move()
        which = req.WhichOneof("action_parameters")
        if which == "reach_joint_angles":
            cja = req.reach_joint_angles
            q_goal = self._joint_goal(cja.joint_angles)
            c = cja.constraint
            if c.type == pb.JOINT_CONSTRAINT_DURATION and c.value > 0:
                duration = max(float(c.value), self.arm.plan_duration(q_goal))
            elif c.type == pb.JOINT_CONSTRAINT_SPEED and c.value > 0:
                duration = self.arm.plan_duration(q_goal, np.full(7, np.radians(c.value)))
            else:
                duration = self.arm.plan_duration(q_goal)
            self._start_motion(conn, q_goal, duration, pb.REACH_JOINT_ANGLES)
        elif which == "reach_pose":
            cp = req.reach_pose
            p = cp.target_pose
            T = pose_deg_to_matrix(p.x, p.y, p.z, p.theta_x, p.theta_y, p.theta_z)
            q_now = self.arm.q()
            res = await asyncio.to_thread(self.arm.kin.ik, T, q_now)
            if not bool(res.feasible[0]):
                raise TwinReply(ErrorCode.DEVICE, SubError.CONTROL_OUTSIDE_WORKSPACE,
                                f"no IK solution (err {res.err_pos[0]:.4f} m)")
            q_goal = res.q[0]
            duration = self.arm.plan_duration(q_goal)
            T_now = self.arm.kin.fk(q_now)[0]
            dist = float(np.linalg.norm(T[:3, 3] - T_now[:3, 3]))
            c = cp.constraint
            if c.WhichOneof("type") == "speed" and c.speed.translation > 0:
                duration = max(duration, dist / c.speed.translation)
            elif c.WhichOneof("type") == "duration" and c.duration > 0:
                duration = max(duration, float(c.duration))
            self._start_motion(conn, q_goal, duration, pb.REACH_POSE)
        else:
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"unsupported action parameters {which}")

    async def _on_ReadAllActions(self, conn, req: pb.RequestedActionType, _h) -> pb.ActionList:
        out = pb.ActionList()
        if req.action_type in (pb.REACH_JOINT_ANGLES, pb.ACTION_TYPE_UNSPECIFIED):
            for ident, (name, deg) in STORED_ACTIONS.items():
                a = out.action_list.add(name=name)
                a.handle.identifier, a.handle.action_type = ident, pb.REACH_JOINT_ANGLES
                for i, d in enumerate(deg):
                    a.reach_joint_angles.joint_angles.joint_angles.add(joint_identifier=i, value=d)
        return out

    async def _on_ReadAction(self, conn, req: pb.ActionHandle, _h) -> pb.Action:
        if req.identifier not in STORED_ACTIONS:
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"no action {req.identifier}")
        return next(a for a in (await self._on_ReadAllActions(conn, pb.RequestedActionType(), _h)).action_list
                    if a.handle.identifier == req.identifier)

    async def _on_ExecuteActionFromReference(self, conn, req: pb.ActionHandle, _h) -> None:
        self._check_can_move()
        if req.identifier not in STORED_ACTIONS:
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"no action {req.identifier}")
        q_goal = deg_to_rad_wrapped(STORED_ACTIONS[req.identifier][1])
        self._start_motion(conn, q_goal, self.arm.plan_duration(q_goal), pb.REACH_JOINT_ANGLES, req.identifier)

    async def _on_StopAction(self, conn, _req, _h) -> None:
        self._abort_motion(SubError.NONE)

    async def _on_Stop(self, conn, _req, _h) -> None:
        self._abort_motion(SubError.NONE)

    async def _on_ApplyEmergencyStop(self, conn, _req, _h) -> None:
        m = self.arm.halt()
        self.arm.estopped = True
        self._set_state(pb.ARMSTATE_IN_FAULT)
        if m is not None:
            self._action_event(pb.ACTION_ABORT, m.action_id, pb.REACH_JOINT_ANGLES, SubError.ROBOT_IN_EMERGENCY_STOP)

    async def _on_ClearFaults(self, conn, _req, _h) -> None:
        self.arm.estopped = self.arm.in_fault = False
        self._set_state(pb.ARMSTATE_SERVOING_READY)

    async def _on_SetServoingMode(self, conn, req: pb.ServoingModeInformation, _h) -> None:
        if req.servoing_mode not in (pb.SINGLE_LEVEL_SERVOING, pb.LOW_LEVEL_SERVOING, pb.BYPASS_SERVOING):
            raise TwinReply(ErrorCode.DEVICE, SubError.INVALID_PARAM, f"servoing mode {req.servoing_mode}")

    # ------------------------------------------------------------------ state and kinematics

    def _pose_msg(self, pose: tuple[float, ...]) -> pb.Pose:
        x, y, z, tx, ty, tz = pose
        return pb.Pose(x=x, y=y, z=z, theta_x=tx, theta_y=ty, theta_z=tz)

    def _joint_msg(self, q: np.ndarray) -> pb.JointAngles:
        out = pb.JointAngles()
        for i, d in enumerate(np.degrees(q) % 360.0):
            out.joint_angles.add(joint_identifier=i, value=float(d))
        return out

    async def _on_GetMeasuredCartesianPose(self, conn, _req, _h) -> pb.Pose:
        return self._pose_msg(self.arm.pose_deg())

    async def _on_GetMeasuredJointAngles(self, conn, _req, _h) -> pb.JointAngles:
        return self._joint_msg(self.arm.q())

    async def _on_GetArmState(self, conn, _req, _h) -> pb.ArmStateInformation:
        if self._state == pb.ARMSTATE_SERVOING_PLAYING_SEQUENCE and not self.arm.moving:
            self._set_state(pb.ARMSTATE_SERVOING_READY)
        return pb.ArmStateInformation(active_state=self._state)

    async def _on_ComputeForwardKinematics(self, conn, req: pb.JointAngles, _h) -> pb.Pose:
        q = self._joint_goal(req)
        return self._pose_msg(self.arm.pose_deg(q))

    async def _on_ComputeInverseKinematics(self, conn, req: pb.IKData, _h) -> pb.JointAngles:
        p = req.cartesian_pose
        T = pose_deg_to_matrix(p.x, p.y, p.z, p.theta_x, p.theta_y, p.theta_z)
        seed = self._joint_goal(req.guess) if len(req.guess.joint_angles) else self.arm.q()
        res = await asyncio.to_thread(self.arm.kin.ik, T, seed)
        if not bool(res.feasible[0]):
            raise TwinReply(ErrorCode.DEVICE, SubError.METHOD_FAILED, f"no IK solution (err {res.err_pos[0]:.4f} m)")
        return self._joint_msg(res.q[0])

    def feedback(self, frame_id: int) -> pb.Feedback:
        q = self.arm.q()
        vel = np.degrees(self.arm.velocity())
        x, y, z, tx, ty, tz = self.arm.pose_deg(q)
        fb = pb.Feedback(frame_id=frame_id & 0xFFFF)
        fb.base.active_state = self._state
        fb.base.tool_pose_x, fb.base.tool_pose_y, fb.base.tool_pose_z = x, y, z
        fb.base.tool_pose_theta_x, fb.base.tool_pose_theta_y, fb.base.tool_pose_theta_z = tx, ty, tz
        for d, v in zip(np.degrees(q) % 360.0, vel, strict=True):
            fb.actuators.add(position=float(d), velocity=float(v))
        return fb

    # ------------------------------------------------------------------ UDP (BaseCyclic)

    def _handle_datagram(self, data: bytes, addr: Any) -> None:
        assert self._udp is not None
        conn = self._udp_conns.admit(addr, lambda: _Connection(self, None, (self._udp, addr), str(addr[0])))
        if conn is None:  # every slot holds a live cyclic session: the newcomer is ignored
            return
        conn.last_rx = time.monotonic()
        try:
            frame = decode_frame(data)
        except KortexProtocolError as exc:
            h = exc.header or FrameHeader(frame_type=FrameType.RESPONSE)
            self._send_error(conn, FrameHeader(**{**h.__dict__, "frame_type": FrameType.RESPONSE}),
                             ErrorCode.PROTOCOL_SERVER, exc.sub_error, str(exc))
            return
        h = frame.header
        reply = FrameHeader.for_uid(FrameType.RESPONSE, h.uid, message_id=h.message_id,
                                    session_id=conn.session.session_id if conn.session else 0)
        if h.uid == UID.CreateSession:
            self.udp_create_sessions += 1
            if self.faults.ignore_udp_create_session:
                return
            try:
                req = parse_message(pb.CreateSessionInfo, frame.payload, h)
                conn.logging_in = True  # not evictable while its session is being opened
                self._spawn(self._udp_session(conn, req, reply))
            except KortexProtocolError as exc:
                self._send_error(conn, reply, ErrorCode.PROTOCOL_SERVER, exc.sub_error, str(exc))
            return
        if conn.session is None:
            self._send_error(conn, reply, ErrorCode.PROTOCOL_SERVER, SubError.INVALID_SESSION, "no UDP session")
        elif h.uid == UID.RefreshFeedback:
            conn.send(KortexFrame(reply, self.feedback(h.message_id).SerializeToString()))
        elif h.uid in (UID.KeepAlive, UID.CloseSession):
            if h.uid == UID.CloseSession:
                conn.session = None
            conn.send(KortexFrame(reply))
        else:
            self._send_error(conn, reply, ErrorCode.PROTOCOL_SERVER, SubError.UNSUPPORTED_SERVICE,
                             "UDP carries BaseCyclic only")

    async def _udp_session(self, conn: _Connection, req: pb.CreateSessionInfo, reply: FrameHeader) -> None:
        conn.logging_in = True
        try:
            await self._on_CreateSession(conn, req, reply)
        except TwinReply as exc:
            self._send_error(conn, reply, exc.code, exc.sub, exc.text)
            return
        finally:
            conn.logging_in = False
        conn.send(KortexFrame(FrameHeader(**{**reply.__dict__, "session_id": conn.session.session_id})))


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, server: KortexTwinServer) -> None:
        self.server = server

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.server._handle_datagram(data, addr)


class KortexTwinThread:
    """A twin on its own event loop in a daemon thread (for sync code and other loops)."""

    def __init__(self, **server_kwargs: Any) -> None:
        self._kwargs = server_kwargs
        self.server: KortexTwinServer | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def start(self, timeout: float = 30.0) -> KortexTwinServer:
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                self.server = KortexTwinServer(**self._kwargs)
                loop.run_until_complete(self.server.start())
            except BaseException as exc:  # noqa: BLE001 - handed to the starting thread
                failure.append(exc)
                ready.set()
                loop.close()
                return
            ready.set()
            loop.run_forever()
            loop.run_until_complete(self.server.stop())
            loop.close()

        self._thread = threading.Thread(target=run, name="kortex-twin", daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise TimeoutError(f"kortex twin did not start within {timeout} s")
        if failure:
            raise failure[0]
        assert self.server is not None
        return self.server

    def call(self, fn, *args: Any) -> Any:
        """Run ``fn(*args)`` on the twin's loop and return its result (for test controls)."""
        assert self._loop is not None
        fut: asyncio.Future = asyncio.run_coroutine_threadsafe(_as_coro(fn, *args), self._loop)
        return fut.result(10)

    def stop(self) -> None:
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)


async def _as_coro(fn, *args: Any) -> Any:
    return fn(*args)
