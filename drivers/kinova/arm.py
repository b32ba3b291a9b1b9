"""``KortexArm``: the HAL ``Arm`` over the Kortex client (config ``arm.type = "kortex"``).

State comes from BaseCyclic feedback over UDP at ``arm.cyclic_rate_hz``; ArmState notifications
keep the fault flags current between feedback cycles. Moves complete (ACTION_END) or raise:
ArmFaultError on fault / e-stop, DeviceTimeoutError after StopAction on timeout, DeviceOperationError
on abort or lost connection (the arm is then reported DISCONNECTED: the controller stops motions on
its connection inactivity timeout). The TCP tool frame is Kortex's tool frame; with no tool
configured that is assumed to be ``end_effector_link`` (unconfirmed, GEN3.md).

``arm.options``: :class:`~nbs_edge.drivers.kinova.options.KortexOptions` (cyclic feedback, client
I/O thread, inactivity timeouts). Credentials come from the config or the environment
(``ArmConfig.credentials``); this module holds none.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from typing import Any

import numpy as np

from nbs_edge.config import validate_options
from nbs_edge.drivers.kinova import units
from nbs_edge.drivers.kinova.client import KortexArmFault, KortexClient, KortexConnectionLost
from nbs_edge.drivers.kinova.codec import UID
from nbs_edge.drivers.kinova.io_thread import IoThread
from nbs_edge.drivers.kinova.limits import MotionLimits
from nbs_edge.drivers.kinova.options import KortexOptions
from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ArmFaultError, DeviceOperationError
from nbs_edge.hal.base import DeviceBase, ReadingBuffer
from nbs_edge.hal.probe import ProbeResult
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance

log = logging.getLogger("nbs_edge.drivers.kinova")

_FAULT_STATES = {pb.ARMSTATE_IN_FAULT}
_MOVING_STATES = {pb.ARMSTATE_SERVOING_PLAYING_SEQUENCE, pb.ARMSTATE_SERVOING_MANUALLY_CONTROLLED}


class KortexArm(DeviceBase):
    """Kinova Gen3 7-DoF through Kortex TCP 10000 / UDP 10001."""

    kind = "arm"

    def __init__(self, arm_cfg: Any, kinematics: Any | None = None, options: KortexOptions | None = None) -> None:
        super().__init__(arm_cfg.id)
        self.cfg = arm_cfg
        self._kin = kinematics
        opts = options if options is not None else validate_options(KortexOptions, arm_cfg.options, "arm.options",
                                                                     "Kortex options")
        self._io_thread = IoThread(f"kortex-io-{arm_cfg.id}") if opts.io_thread else None
        self._cyclic = opts.cyclic
        self._conn_ms = opts.connection_inactivity_ms
        self._session_ms = opts.session_inactivity_ms
        self.client: KortexClient | None = None
        self._buffer: ReadingBuffer[ArmState] = ReadingBuffer(self.device_id)
        self._seq = 0
        self._arm_state = pb.ARMSTATE_SERVOING_READY
        self._estopped = False
        self._disconnected = False
        self._cyclic_lost: str | None = None  # why feedback stopped for good (the arm is then in fault)

    @classmethod
    def from_config(cls, cfg: Any, context: dict) -> KortexArm:
        kin = context.get("gen3_kinematics")
        if kin is None:
            from nbs_edge.planning.kinematics import Gen3Kinematics

            kin = context["gen3_kinematics"] = Gen3Kinematics.from_config(cfg)
        return cls(cfg.arm, kin)

    @classmethod
    def probe(cls) -> ProbeResult:
        return ProbeResult(True, "pure-Python Kortex client (no SDK); set arm.host to the controller")

    @property
    def dof(self) -> int:
        return 7

    # ------------------------------------------------------------------ lifecycle

    def _kinematics(self) -> Any:
        if self._kin is None:
            from nbs_edge.planning.kinematics import Gen3Kinematics

            self._kin = Gen3Kinematics()
        return self._kin

    async def _endpoint(self) -> tuple[str, int, str, str]:
        """(host, port, user, password) of the controller."""
        user, password = self.cfg.credentials()
        return self.cfg.host, self.cfg.port, user, password

    async def _open(self) -> None:
        cfg = self.cfg
        host, port, user, password = await self._endpoint()
        self._buffer.bind(asyncio.get_running_loop())
        limits = MotionLimits.from_arm_config(cfg, self._kinematics())
        self._disconnected = False
        if self._io_thread is not None:
            self._io_thread.start()
        try:
            await self._io(self._connect(host, port, user, password, limits))
        except BaseException:
            await self._close()
            raise
        del user, password

    async def _connect(self, host: str, port: int, user: str, password: str, limits: MotionLimits) -> None:
        """Runs on the I/O loop: the client and its tasks live there."""
        cfg = self.cfg
        self.client = KortexClient(host, port, device_id=0, request_timeout=cfg.request_timeout_s,
                                   keepalive_period=cfg.keepalive_period_s, limits=limits)
        self.client.on_disconnect(self._on_disconnect)
        self.client.on_cyclic_event(self._on_cyclic_event)
        await self.client.connect(user, password, session_inactivity_ms=self._session_ms,
                                  connection_inactivity_ms=self._conn_ms, udp=self._cyclic)
        await self.client.set_servoing_mode(pb.SINGLE_LEVEL_SERVOING)
        await self.client.subscribe(UID.OnNotificationArmStateTopic, self._on_arm_state)
        self._arm_state = await self.client.get_arm_state()
        if self._cyclic:
            assert self.client.udp is not None
            self.client.udp.start_cyclic(cfg.cyclic_rate_hz, self._on_feedback)
        else:
            self._buffer.publish(await self._query_state())

    async def _io(self, coro):
        """Await ``coro`` on the client's I/O loop (or here when io_thread is off)."""
        if self._io_thread is None:
            return await coro
        return await self._io_thread.run(coro)

    async def _close(self) -> None:
        if self.client is not None:
            try:
                await self._io(self.client.close())
            finally:
                self.client = None
        if self._io_thread is not None:
            await asyncio.to_thread(self._io_thread.stop)

    def _on_cyclic_event(self, event: Any) -> None:
        """The UDP cyclic session was lost, re-opened, or lost for good (then: fault, so the run stops the arm)."""
        self._notice(f"cyclic_{event.kind}", event.message, event.data)
        if event.kind == "session_failed":
            self._cyclic_lost = event.message
            log.error("arm '%s': %s; stopping the arm", self.device_id, event.message)
            client = self.client
            if client is not None:  # this runs on the client's loop: stop now, before anyone asks
                task = asyncio.get_running_loop().create_task(client.stop())
                task.add_done_callback(lambda t: t.cancelled() or t.exception())

    def _on_disconnect(self, exc: Exception) -> None:
        self._disconnected = True
        log.error("arm '%s': %s; the controller stops motions on its connection inactivity timeout",
                  self.device_id, exc)
        if self.client is not None and self.client.udp is not None:
            self.client.udp.stop_cyclic()

    # ------------------------------------------------------------------ state

    def _mode(self) -> ArmMode:
        if self._disconnected:
            return ArmMode.DISCONNECTED
        if self._estopped:
            return ArmMode.ESTOP
        if self._arm_state in _FAULT_STATES or self._cyclic_lost:
            return ArmMode.FAULT
        if self._arm_state in _MOVING_STATES:
            return ArmMode.MOVING
        return ArmMode.IDLE

    def _faults(self) -> tuple[str, ...]:
        if self._estopped:
            return ("emergency_stop",)
        if self._arm_state in _FAULT_STATES:
            return ("ARMSTATE_IN_FAULT",)
        if self._cyclic_lost:
            return (f"cyclic feedback lost: {self._cyclic_lost}",)
        return ()

    def _make_state(self, q: np.ndarray, T: np.ndarray) -> ArmState:
        self._seq += 1
        return ArmState(joint_positions=np.asarray(q, dtype=np.float64), T_base_tcp=T, mode=self._mode(),
                        provenance=Provenance.now(self.device_id, self._seq), faults=self._faults())

    def _on_feedback(self, fb: pb.Feedback) -> None:
        if len(fb.actuators) != 7:
            return
        # fb.base.active_state is not used: ArmState notifications and replies share the TCP stream, so
        # they are ordered with our own commands (a feedback datagram may predate a ClearFaults reply)
        q = units.wire_deg_to_rad([a.position for a in fb.actuators])
        b = fb.base
        T = units.wire_pose_to_matrix(b.tool_pose_x, b.tool_pose_y, b.tool_pose_z, b.tool_pose_theta_x,
                                      b.tool_pose_theta_y, b.tool_pose_theta_z)
        self._buffer.publish(self._make_state(q, T))

    def _on_arm_state(self, note: pb.ArmStateNotification) -> None:
        self._arm_state = note.active_state

    async def _query_state(self) -> ArmState:
        assert self.client is not None
        q = await self.client.get_measured_joint_angles()
        T = await self.client.get_measured_pose()
        self._arm_state = await self.client.get_arm_state()
        return self._make_state(q, T)

    def _client(self) -> KortexClient:
        self._require_connected()
        assert self.client is not None
        if self._disconnected:
            raise KortexConnectionLost(f"arm '{self.device_id}': connection to {self.client.where} lost")
        return self.client

    async def read(self, timeout: float) -> ArmState:
        self._require_connected()
        if not self._cyclic:
            state = await self._io(self._query_state())
            self._buffer.publish(state)
        return await self._buffer.wait_fresh(timeout)

    def latest(self, max_age: float) -> ArmState:
        self._require_connected()
        return self._buffer.latest(max_age)

    async def state(self) -> ArmState:
        """The newest state: cyclic feedback if fresh (two periods), else queried over TCP."""
        self._client()
        if self._cyclic:
            try:
                st = self._buffer.latest(2.0 / self.cfg.cyclic_rate_hz + 0.05)
            except DeviceOperationError:
                pass
            else:  # flags as of now, not as of the feedback cycle
                if st.mode != self._mode() or st.faults != self._faults():
                    st = dataclasses.replace(st, mode=self._mode(), faults=self._faults())
                return st
        state = await self._io(self._query_state())
        self._buffer.publish(state)
        return state

    # ------------------------------------------------------------------ motion

    def _check_not_faulted(self) -> None:
        if self._estopped or self._arm_state in _FAULT_STATES or self._cyclic_lost:
            raise ArmFaultError(f"arm '{self.device_id}': in fault ({', '.join(self._faults())}); clear_faults() first")

    async def _settled_state(self) -> ArmState:
        if self._cyclic_lost:  # no feedback will come: say why rather than wait for it
            raise ArmFaultError(f"arm '{self.device_id}': cyclic feedback lost: {self._cyclic_lost}")
        t_end = time.monotonic()
        if self._cyclic:  # a feedback cycle that started after the END notification
            for _ in range(5):
                st = await self._buffer.wait_fresh(max(0.5, 5.0 / self.cfg.cyclic_rate_hz))
                if st.provenance.t_host_ns >= int(t_end * 1e9):
                    return st
            return st
        return await self.state()

    async def move_to_pose(self, T_base_tcp: np.ndarray, timeout: float) -> ArmState:
        client = self._client()
        self._check_not_faulted()
        try:
            await self._io(client.reach_pose(np.asarray(T_base_tcp, dtype=np.float64), timeout))
        except KortexArmFault:
            self._arm_state = pb.ARMSTATE_IN_FAULT
            raise
        return await self._settled_state()

    async def move_joints(self, q: np.ndarray, timeout: float) -> ArmState:
        client = self._client()
        self._check_not_faulted()
        q_now = None
        if self._cyclic:
            try:
                q_now = self._buffer.latest(0.5).joint_positions
            except DeviceOperationError:
                q_now = None
        try:
            await self._io(client.reach_joint_angles(np.asarray(q, dtype=np.float64), timeout, q_now=q_now))
        except KortexArmFault:
            self._arm_state = pb.ARMSTATE_IN_FAULT
            raise
        return await self._settled_state()

    async def move_linear(self, T_base_tcp: np.ndarray, speed_m_s: float, timeout: float) -> ArmState:
        """ReachPose with a Cartesian speed constraint (limits checked by the client before sending)."""
        client = self._client()
        self._check_not_faulted()
        try:
            await self._io(client.move_linear(np.asarray(T_base_tcp, dtype=np.float64), speed_m_s, timeout))
        except KortexArmFault:
            self._arm_state = pb.ARMSTATE_IN_FAULT
            raise
        return await self._settled_state()

    async def stop(self) -> None:
        await self._io(self._client().stop())

    async def emergency_stop(self) -> None:
        """Sent on the client's priority path; latched until clear_faults()."""
        await self._io(self._client().emergency_stop())
        self._estopped = True

    async def clear_faults(self) -> None:
        await self._io(self._client().clear_faults())
        self._estopped = False
        self._arm_state = await self._io(self._client().get_arm_state())
