"""Asyncio Kortex client: TCP session, keep-alive, RPCs by messageId, notifications by handle, motions.

Wire facts: shared/design/KORTEX.md. One TCP connection (port 10000) carries every service; the
UDP channel (port 10001, :mod:`.cyclic`) has its own session. Design points:

- requests are matched to replies by the 16-bit messageId (wrapping, never reusing a pending id);
  replies with unknown ids are dropped (client sub-error 14) and counted;
- at most ``max_in_flight`` ordinary requests are outstanding; the *priority path* (e-stop, stop,
  keep-alive) bypasses that limit and the write backpressure, so it never waits behind them;
- a keep-alive task sends KeepAlive whenever nothing was sent for ``keepalive_period`` s; it never
  awaits another RPC. Silence from the controller for ``dead_after_s`` counts as a lost connection;
- a lost connection fails every pending request and every move waiter at once with
  :class:`KortexConnectionLost`;
- the UDP cyclic session re-opens itself when the controller drops it (:mod:`.cyclic`); ``on_cyclic_event``
  reports each loss and re-open, and the failure (:class:`CyclicSessionLost`) when it cannot;
- SI units everywhere in this API (rad, m, 4x4 poses); degrees and Euler angles only at the wire
  (:mod:`.units`). Credentials are sent in CreateSession and never logged or stored on disk; the UDP
  channel keeps them in memory to re-open a lost cyclic session.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nbs_edge.drivers.kinova import units
from nbs_edge.drivers.kinova.codec import (
    DEFAULT_MAX_FRAME,
    FUNCTIONS,
    TOPICS,
    UID,
    ErrorCode,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexProtocolError,
    SubError,
    TcpDeframer,
    decode_frame,
    encode_tcp,
    parse_message,
    sub_error_name,
)
from nbs_edge.drivers.kinova.cyclic import CyclicEvent, CyclicSessionLost, UdpChannel
from nbs_edge.drivers.kinova.limits import MotionLimits
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import (
    ArmFaultError,
    DeviceOperationError,
    DeviceTimeoutError,
    DeviceUnavailableError,
    NotConnectedError,
)

log = logging.getLogger("nbs_edge.drivers.kinova")

FAULT_SUB_ERRORS = {SubError.ROBOT_IN_FAULT, SubError.ROBOT_IN_EMERGENCY_STOP}


class KortexError(DeviceOperationError):
    """The controller answered with an error (errorCode + subErrorCode)."""

    def __init__(self, function: str, code: int, sub: int, text: str = "", where: str = "") -> None:
        self.function, self.code, self.sub, self.text = function, code, sub, text
        try:
            code_name = ErrorCode(code).name
        except ValueError:
            code_name = str(code)
        super().__init__(f"kortex {where}: {function} failed: {code_name}+{sub_error_name(sub)}"
                         + (f" ({text})" if text else ""))


class KortexArmFault(KortexError, ArmFaultError):
    """An error reply saying the arm is in fault or e-stopped."""


class KortexConnectionLost(DeviceOperationError):
    """The TCP connection ended (EOF, reset, or controller silent past ``dead_after_s``)."""


class ActionAborted(DeviceOperationError):
    """A motion ended with ACTION_ABORT."""

    def __init__(self, message: str, abort_details: int) -> None:
        super().__init__(message)
        self.abort_details = abort_details


class ActionFault(ActionAborted, ArmFaultError):
    """A motion aborted because the arm faulted or was e-stopped."""


@dataclass
class ClientStats:
    requests: int = 0
    keepalives_sent: int = 0
    keepalives_missed: int = 0
    unknown_replies: int = 0
    protocol_errors: int = 0
    notifications: int = 0
    loop_stalls: int = 0  # the event loop was blocked for several keep-alive periods
    last_rx: float = field(default_factory=time.monotonic)


@dataclass
class _ActionWaiter:
    future: asyncio.Future
    replied: bool = False
    started_id: int | None = None


class KortexClient:
    """One Kortex controller connection. ``await connect(user, password)``; ``await close()``."""

    def __init__(self, host: str, port: int = 10000, udp_port: int | None = None, *, device_id: int = 0,
                 max_frame: int = DEFAULT_MAX_FRAME, request_timeout: float = 10.0, keepalive_period: float = 0.15,
                 max_in_flight: int = 32, limits: MotionLimits | None = None,
                 dead_after_s: float | None = None, cyclic_reopen_budget_s: float = 5.0) -> None:
        self.host, self.port = host, port
        self.udp_port = port + 1 if udp_port is None else udp_port
        self.device_id = device_id
        self.max_frame = max_frame
        self.request_timeout = request_timeout
        self.keepalive_period = keepalive_period
        self.limits = limits
        self.dead_after_s = dead_after_s
        self.where = f"{host}:{port}"
        self.session_id = 0
        self.stats = ClientStats()
        self.udp: UdpChannel | None = None
        self.cyclic_reopen_budget_s = cyclic_reopen_budget_s
        self._cyclic_callbacks: list[Callable[[CyclicEvent], None]] = []
        self.keepalive_paused = False  # test hook: silence the keep-alive task
        self._max_in_flight = max_in_flight
        self._in_flight: asyncio.Semaphore | None = None
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._msg_id = 0
        self._pending: dict[int, tuple[asyncio.Future, int]] = {}
        self._topics: dict[tuple[int, int], tuple[type, Callable]] = {}
        self._tasks: list[asyncio.Task] = []
        self._last_send = 0.0
        self._lost: KortexConnectionLost | None = None
        self._open = False
        self._action_handle: int | None = None
        self._action_waiters: list[_ActionWaiter] = []
        self._disconnect_callbacks: list[Callable[[Exception], None]] = []

    # ------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._open and self._lost is None

    async def connect(self, username: str, password: str, *, session_inactivity_ms: int = 60000,
                      connection_inactivity_ms: int = 2000, udp: bool = True, connect_timeout: float = 5.0) -> None:
        """Open TCP, CreateSession, start keep-alive; with ``udp`` also open the cyclic channel and its session."""
        try:
            self._reader, self._writer = await asyncio.wait_for(
                asyncio.open_connection(self.host, self.port), connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise DeviceUnavailableError(f"kortex {self.where}: cannot connect: {exc}") from exc
        self._in_flight = asyncio.Semaphore(self._max_in_flight)
        self._lost = None
        self._open = True
        self.stats = ClientStats()
        if self.dead_after_s is None:
            self.dead_after_s = max(1.0, connection_inactivity_ms / 1000.0)
        self._tasks = [asyncio.ensure_future(self._read_loop())]
        info = pb.CreateSessionInfo(username=username, password=password,
                                    session_inactivity_timeout=session_inactivity_ms,
                                    connection_inactivity_timeout=connection_inactivity_ms)
        try:
            await self.call(UID.CreateSession, info, timeout=min(self.request_timeout, 5.0))
        except BaseException:
            await self._teardown()
            raise
        del info
        self._tasks.append(asyncio.ensure_future(self._keepalive_loop()))
        log.info("kortex %s: session %d open", self.where, self.session_id)
        if udp:
            self.udp = UdpChannel(self.host, self.udp_port, self.device_id,
                                  reopen_budget_s=self.cyclic_reopen_budget_s)
            for cb in self._cyclic_callbacks:
                self.udp.on_event(cb)
            try:
                await self.udp.open(username, password, session_inactivity_ms, connection_inactivity_ms)
            except BaseException:
                await self.close()
                raise

    async def close(self) -> None:
        """CloseSession (1 s timeout) then the sockets; idempotent."""
        if not self._open:
            return
        if self.udp is not None:
            await self.udp.close()
            self.udp = None
        if self._lost is None:
            with contextlib.suppress(Exception):
                await self.call(UID.CloseSession, timeout=1.0, priority=True)
        await self._teardown()
        log.info("kortex %s: closed", self.where)

    async def _teardown(self) -> None:
        self._open = False
        current = asyncio.current_task()
        for task in self._tasks:
            if task is not current:
                task.cancel()
        await asyncio.gather(*(t for t in self._tasks if t is not current), return_exceptions=True)
        self._tasks = []
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._writer.wait_closed(), 1.0)
            self._writer = None
        self._fail_all(self._lost or KortexConnectionLost(f"kortex {self.where}: client closed"))
        self._topics.clear()
        self._action_handle = None

    def on_disconnect(self, callback: Callable[[Exception], None]) -> None:
        self._disconnect_callbacks.append(callback)

    @property
    def cyclic_failure(self) -> CyclicSessionLost | None:
        """Why cyclic feedback stopped for good (the session was lost and not re-opened), else None."""
        return self.udp.failure if self.udp is not None else None

    def on_cyclic_event(self, callback: Callable[[CyclicEvent], None]) -> None:
        """``callback(event)`` (on the client's loop) when the UDP cyclic session is lost, re-opened, or lost
        for good (``event.kind == "session_failed"``, ``event.error`` a CyclicSessionLost: stop the arm)."""
        self._cyclic_callbacks.append(callback)
        if self.udp is not None:
            self.udp.on_event(callback)

    def _connection_lost(self, reason: str) -> None:
        if self._lost is not None:
            return
        self._lost = KortexConnectionLost(f"kortex {self.where}: connection lost: {reason}")
        log.error("%s", self._lost)
        if self._writer is not None:
            self._writer.transport.abort()
        self._fail_all(self._lost)
        for cb in self._disconnect_callbacks:
            try:
                cb(self._lost)
            except Exception:  # noqa: BLE001
                log.exception("kortex disconnect callback failed")

    def _fail_all(self, exc: Exception) -> None:
        """Fail every pending request and move waiter (a fresh exception each: tracebacks stay short)."""
        for fut, _uid in self._pending.values():
            if not fut.done():
                fut.set_exception(type(exc)(str(exc)))
        self._pending.clear()
        for w in self._action_waiters:
            if not w.future.done():
                w.future.set_exception(type(exc)(str(exc)))

    # ------------------------------------------------------------------ requests

    def _next_message_id(self) -> int:
        for _ in range(0x10000):
            self._msg_id = (self._msg_id + 1) & 0xFFFF
            if self._msg_id not in self._pending:
                return self._msg_id
        raise DeviceOperationError(f"kortex {self.where}: 65536 requests pending")

    def _write_request(self, uid: int, payload: bytes) -> asyncio.Future:
        if self._lost is not None:
            raise KortexConnectionLost(str(self._lost))
        if not self._open or self._writer is None:
            raise NotConnectedError(f"kortex {self.where}: not connected")
        mid = self._next_message_id()
        header = FrameHeader.for_uid(FrameType.REQUEST, uid, message_id=mid, session_id=self.session_id,
                                     device_id=self.device_id)
        fut = asyncio.get_running_loop().create_future()
        fut.add_done_callback(_consume)  # a reply nobody awaits any more must not warn at exit
        self._pending[mid] = (fut, uid)
        self._writer.write(encode_tcp(KortexFrame(header, payload)))
        self._last_send = time.monotonic()
        self.stats.requests += 1
        return fut

    async def call(self, uid: int, request=None, *, timeout: float | None = None, priority: bool = False):
        """Send one request and return the parsed reply (the function's output message).

        ``priority`` requests skip the in-flight limit and write backpressure. Raises KortexError
        (KortexArmFault for fault/e-stop sub-errors), DeviceTimeoutError, KortexConnectionLost.
        """
        fn = FUNCTIONS[uid]
        payload = b"" if request is None else request.SerializeToString()
        timeout = self.request_timeout if timeout is None else timeout
        if priority:
            fut = self._write_request(uid, payload)
            return await self._await_reply(fut, fn.name, timeout)
        if self._in_flight is None:
            raise NotConnectedError(f"kortex {self.where}: not connected")
        async with self._in_flight:
            fut = self._write_request(uid, payload)
            with contextlib.suppress(ConnectionError):
                assert self._writer is not None
                await self._writer.drain()
            return await self._await_reply(fut, fn.name, timeout)

    async def _await_reply(self, fut: asyncio.Future, name: str, timeout: float):
        try:
            return await asyncio.wait_for(asyncio.shield(fut), timeout)
        except TimeoutError as exc:
            for mid, (f, _uid) in list(self._pending.items()):
                if f is fut:
                    del self._pending[mid]
            raise DeviceTimeoutError(f"kortex {self.where}: no reply to {name} within {timeout:.3f} s") from exc

    # ------------------------------------------------------------------ reading

    async def _read_loop(self) -> None:
        assert self._reader is not None
        deframer = TcpDeframer(self.max_frame)
        reason = "EOF from controller"
        try:
            while True:
                data = await self._reader.read(65536)
                if not data:
                    deframer.eof()
                    break
                self.stats.last_rx = time.monotonic()
                for item in deframer.feed(data):
                    if isinstance(item, KortexProtocolError):
                        self.stats.protocol_errors += 1
                        log.warning("kortex %s: %s (resynchronised)", self.where, item)
                    else:
                        self._on_frame(item)
        except KortexProtocolError as exc:
            reason = str(exc)
        except (ConnectionError, OSError) as exc:
            reason = f"{type(exc).__name__}: {exc}"
        self._connection_lost(reason)

    def _on_frame(self, data: bytes) -> None:
        try:
            frame = decode_frame(data)
        except KortexProtocolError as exc:
            self.stats.protocol_errors += 1
            h = exc.header
            entry = self._pending.pop(h.message_id, None) if h is not None and h.frame_type == FrameType.RESPONSE \
                else None
            if entry is not None and not entry[0].done():
                entry[0].set_exception(exc)
            log.warning("kortex %s: dropped frame: %s", self.where, exc)
            return
        h = frame.header
        if h.frame_type == FrameType.RESPONSE:
            self._on_response(frame)
        elif h.frame_type == FrameType.NOTIFICATION:
            self._on_notification(frame)
        else:
            log.debug("kortex %s: ignored frame type %d", self.where, h.frame_type)

    def _on_response(self, frame: KortexFrame) -> None:
        h = frame.header
        if h.session_id:
            self.session_id = h.session_id
        entry = self._pending.pop(h.message_id, None)
        if entry is None:
            self.stats.unknown_replies += 1  # client-side UNREGISTERED_FRAME_RECEIVED
            log.debug("kortex %s: reply to unknown message %d dropped", self.where, h.message_id)
            return
        fut, uid = entry
        if fut.done():
            return
        fn = FUNCTIONS[uid]
        if h.error_code or h.sub_error_code:
            code, sub, text = h.error_code, h.sub_error_code, ""
            with contextlib.suppress(KortexProtocolError):
                err = parse_message(pb.Error, frame.payload, h)
                if err.error_code:
                    code, sub, text = err.error_code, err.error_sub_code, err.error_sub_string
            cls = KortexArmFault if sub in FAULT_SUB_ERRORS else KortexError
            fut.set_exception(cls(fn.name, code, sub, text, self.where))
            return
        try:
            fut.set_result(parse_message(fn.response, frame.payload, h))
        except KortexProtocolError as exc:
            fut.set_exception(exc)

    def _on_notification(self, frame: KortexFrame) -> None:
        h = frame.header
        entry = self._topics.get((h.service_id, h.message_id))
        if entry is None:
            log.debug("kortex %s: notification for unknown handle %d", self.where, h.message_id)
            return
        self.stats.notifications += 1
        msg_type, callback = entry
        try:
            callback(parse_message(msg_type, frame.payload, h))
        except KortexProtocolError as exc:
            log.warning("kortex %s: bad notification: %s", self.where, exc)
        except Exception:  # noqa: BLE001
            log.exception("kortex notification callback failed")

    # ------------------------------------------------------------------ keep-alive

    async def _keepalive_loop(self) -> None:
        period = self.keepalive_period
        last_tick = time.monotonic()
        grace_until = 0.0
        while True:
            now = time.monotonic()
            if now - last_tick > 3 * period + 0.05:
                # our own event loop stalled: the reader has not had its turn yet, so silence measured
                # now says nothing about the controller; give the reader time to catch up
                self.stats.loop_stalls += 1
                grace_until = now + max(0.5, 3 * period)
            last_tick = now
            silent = now - self.stats.last_rx
            if silent > (self.dead_after_s or math.inf) and now > grace_until and not self.keepalive_paused:
                self._connection_lost(f"controller silent for {silent:.2f} s")
                return
            due = self._last_send + period
            if now < due:
                await asyncio.sleep(due - now)
                continue
            if self.keepalive_paused:
                await asyncio.sleep(period)
                continue
            try:
                fut = self._write_request(UID.KeepAlive, b"")
            except (KortexConnectionLost, NotConnectedError):
                return
            self.stats.keepalives_sent += 1
            asyncio.get_running_loop().call_later(max(0.12, 2 * period), self._expire, fut)

    def _expire(self, fut: asyncio.Future) -> None:
        if not fut.done():
            self.stats.keepalives_missed += 1
            for mid, (f, _uid) in list(self._pending.items()):
                if f is fut:
                    del self._pending[mid]
            fut.cancel()

    # ------------------------------------------------------------------ notifications

    async def subscribe(self, topic_uid: int, callback: Callable) -> int:
        """OnNotification*Topic -> handle; ``callback(message)`` runs on the loop for each notification."""
        handle = await self.call(topic_uid, pb.NotificationOptions())
        self._topics[(topic_uid >> 16, handle.identifier & 0xFFFF)] = (TOPICS[topic_uid], callback)
        return handle.identifier

    async def unsubscribe(self, topic_uid: int, handle: int) -> None:
        self._topics.pop((topic_uid >> 16, handle & 0xFFFF), None)
        await self.call(UID.Unsubscribe, pb.NotificationHandle(identifier=handle))

    def _on_action(self, note: pb.ActionNotification) -> None:
        for w in list(self._action_waiters):
            if w.future.done():
                continue
            ident = note.handle.identifier
            if note.action_event == pb.ACTION_START and w.started_id is None:
                w.started_id = ident
            elif note.action_event in (pb.ACTION_END, pb.ACTION_ABORT) and (
                    w.started_id == ident or (w.started_id is None and w.replied)):
                # an END/ABORT before our START and before our reply belongs to the pre-empted action
                w.future.set_result(note)

    async def _ensure_action_topic(self) -> None:
        if self._action_handle is None:
            self._action_handle = await self.subscribe(UID.OnNotificationActionTopic, self._on_action)

    # ------------------------------------------------------------------ base RPCs (SI units)

    async def set_servoing_mode(self, mode: int = pb.SINGLE_LEVEL_SERVOING) -> None:
        await self.call(UID.SetServoingMode, pb.ServoingModeInformation(servoing_mode=mode))

    async def get_measured_joint_angles(self) -> np.ndarray:
        """[7] rad in (-pi, pi]."""
        return _joint_angles_to_rad(await self.call(UID.GetMeasuredJointAngles), self.where)

    async def get_measured_pose(self) -> np.ndarray:
        """T_base_tool [4, 4] (the controller's tool frame)."""
        return _pose_to_matrix(await self.call(UID.GetMeasuredCartesianPose))

    async def get_arm_state(self) -> int:
        """ArmState enum value (pb.ARMSTATE_*)."""
        return (await self.call(UID.GetArmState)).active_state

    async def compute_fk(self, q: np.ndarray) -> np.ndarray:
        return _pose_to_matrix(await self.call(UID.ComputeForwardKinematics, _rad_to_joint_angles(q)))

    async def compute_ik(self, T: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        data = pb.IKData(cartesian_pose=_matrix_to_pose(T))
        if guess is not None:
            data.guess.CopyFrom(_rad_to_joint_angles(guess))
        return _joint_angles_to_rad(await self.call(UID.ComputeInverseKinematics, data), self.where)

    async def read_all_actions(self, action_type: int = pb.REACH_JOINT_ANGLES) -> list[pb.Action]:
        return list((await self.call(UID.ReadAllActions, pb.RequestedActionType(action_type=action_type))).action_list)

    async def stop(self) -> None:
        """Stop (priority path)."""
        await self.call(UID.Stop, timeout=min(self.request_timeout, 2.0), priority=True)

    async def stop_action(self) -> None:
        await self.call(UID.StopAction, timeout=min(self.request_timeout, 2.0), priority=True)

    async def emergency_stop(self) -> None:
        """ApplyEmergencyStop on the priority path: never waits behind pending requests."""
        await self.call(UID.ApplyEmergencyStop, timeout=min(self.request_timeout, 2.0), priority=True)

    async def clear_faults(self) -> None:
        await self.call(UID.ClearFaults)

    # ------------------------------------------------------------------ motions

    def _require_limits(self) -> MotionLimits:
        if self.limits is None:
            raise DeviceOperationError(f"kortex {self.where}: no motion limits configured; refusing to move")
        return self.limits

    async def reach_pose(self, T_base_tool: np.ndarray, timeout: float, *, speed: float | None = None,
                         accel: float | None = None, orientation_speed_deg_s: float = 45.0) -> pb.ActionNotification:
        """ExecuteAction(reach_pose) and wait for ACTION_END; limits are checked before anything is sent."""
        limits = self._require_limits()
        speed = limits.max_cartesian_speed if speed is None else float(speed)
        limits.check_pose_move(T_base_tool, speed, accel)
        action = pb.Action(name="nbs_reach_pose")
        action.reach_pose.target_pose.CopyFrom(_matrix_to_pose(T_base_tool))
        action.reach_pose.constraint.speed.translation = speed
        action.reach_pose.constraint.speed.orientation = orientation_speed_deg_s
        return await self._execute(UID.ExecuteAction, action, timeout)

    async def reach_joint_angles(self, q: np.ndarray, timeout: float, *, speed: float | None = None,
                                 q_now: np.ndarray | None = None) -> pb.ActionNotification:
        """ExecuteAction(reach_joint_angles) at ``speed`` rad/s (default: the configured maximum)."""
        limits = self._require_limits()
        speed = limits.max_joint_speed if speed is None else float(speed)
        q = np.asarray(q, dtype=np.float64)
        if limits.kinematics is not None and q_now is None:
            limits.check_joint_move(q, None, speed)  # cheap checks first: nothing is read for a bad target
            q_now = await self.get_measured_joint_angles()
        limits.check_joint_move(q, q_now, speed)
        action = pb.Action(name="nbs_reach_joint_angles")
        action.reach_joint_angles.joint_angles.CopyFrom(_rad_to_joint_angles(q))
        action.reach_joint_angles.constraint.type = pb.JOINT_CONSTRAINT_SPEED
        action.reach_joint_angles.constraint.value = math.degrees(speed)
        return await self._execute(UID.ExecuteAction, action, timeout)

    async def home(self, timeout: float, name: str = "Home") -> pb.ActionNotification:
        """ReadAllActions(REACH_JOINT_ANGLES), pick ``name``, ExecuteActionFromReference."""
        actions = await self.read_all_actions(pb.REACH_JOINT_ANGLES)
        match = [a for a in actions if a.name == name]
        if not match:
            raise DeviceOperationError(f"kortex {self.where}: no stored action named {name!r}")
        return await self._execute(UID.ExecuteActionFromReference, match[0].handle, timeout)

    async def move_linear(self, T_base_tool: np.ndarray, speed_m_s: float, timeout: float, *,
                          orientation_speed_deg_s: float = 45.0) -> pb.ActionNotification:
        """A straight Cartesian line to ``T_base_tool``: ReachPose (the controller's Cartesian trajectory)
        with the translation speed constraint ``speed_m_s``, which must be given and within the configured
        cap; the limits are checked before anything is sent."""
        speed = float(speed_m_s)
        self._require_limits().check_pose_move(np.asarray(T_base_tool, dtype=np.float64), speed, None)
        return await self.reach_pose(T_base_tool, timeout, speed=speed, orientation_speed_deg_s=orientation_speed_deg_s)

    async def _execute(self, uid: int, request, timeout: float) -> pb.ActionNotification:
        if self._lost is not None:
            raise KortexConnectionLost(str(self._lost))
        if not self.connected:
            raise NotConnectedError(f"kortex {self.where}: not connected")
        await self._ensure_action_topic()
        waiter = _ActionWaiter(asyncio.get_running_loop().create_future())
        waiter.future.add_done_callback(_consume)
        self._action_waiters.append(waiter)
        deadline = time.monotonic() + timeout
        try:
            await self.call(uid, request, timeout=timeout)
            waiter.replied = True
            remaining = deadline - time.monotonic()
            try:
                note = await asyncio.wait_for(asyncio.shield(waiter.future), max(0.0, remaining))
            except TimeoutError:
                with contextlib.suppress(Exception):
                    await self.stop_action()
                raise DeviceTimeoutError(
                    f"kortex {self.where}: move did not end within {timeout:.2f} s; StopAction sent") from None
        finally:
            self._action_waiters.remove(waiter)
        if note.action_event == pb.ACTION_ABORT:
            detail = sub_error_name(note.abort_details)
            cls = ActionFault if note.abort_details in FAULT_SUB_ERRORS else ActionAborted
            raise cls(f"kortex {self.where}: move aborted ({detail})", note.abort_details)
        return note


def _consume(fut: asyncio.Future) -> None:
    if not fut.cancelled():
        fut.exception()


def _rad_to_joint_angles(q: np.ndarray) -> pb.JointAngles:
    out = pb.JointAngles()
    for i, d in enumerate(units.rad_to_wire_deg(q)):
        out.joint_angles.add(joint_identifier=i, value=float(d))
    return out


def _joint_angles_to_rad(msg: pb.JointAngles, where: str) -> np.ndarray:
    deg = np.full(len(msg.joint_angles), np.nan)
    for ja in msg.joint_angles:
        if ja.joint_identifier >= len(deg):
            raise KortexProtocolError(f"kortex {where}: joint identifier {ja.joint_identifier} out of range",
                                      SubError.PAYLOAD_DECODING_ERR)
        deg[ja.joint_identifier] = ja.value
    if np.any(~np.isfinite(deg)):
        raise KortexProtocolError(f"kortex {where}: joint angles incomplete or not finite", SubError.PAYLOAD_DECODING_ERR)
    return units.wire_deg_to_rad(deg)


def _pose_to_matrix(p: pb.Pose) -> np.ndarray:
    return units.wire_pose_to_matrix(p.x, p.y, p.z, p.theta_x, p.theta_y, p.theta_z)


def _matrix_to_pose(T: np.ndarray) -> pb.Pose:
    x, y, z, tx, ty, tz = units.matrix_to_wire_pose(T)
    return pb.Pose(x=x, y=y, z=z, theta_x=tx, theta_y=ty, theta_z=tz)
