"""The guarded touch: clearance -> standoff -> approach along the gel axis until contact -> press -> capture
-> retract.

    move_joints(q_via..., q_clearance) (with a clearance pose) monitor on: contact is "early_contact"
    move_linear(standoff, transfer)    ... straight in along the normal, monitored: contact here is a touch
                                       nearer than expected (press, capture, straight back out)
      (without a clearance pose: move_to_pose(standoff), monitored: contact is "early_contact")
    fresh no-contact reference frame at the standoff
    move_linear(end, approach_speed)   monitor: deformation > contact_threshold -> arm.stop()
    move_linear(+press_m, press_speed) the press (monitor: stop before max_press_depth_m)
    capture (arm at rest), retract: move_linear(standoff, retract_speed), move_linear(clearance, transfer)

Safety, enforced by :func:`check_plan` before anything is sent: travel past the expected surface at
most ``max_overtravel_m``; approach and transfer speeds within ``touch.max_speed_m_s`` and the arm's
Cartesian cap; the worst-case press ``contact_threshold + speed * reaction_time_s`` within
``max_press_depth_m`` (for the transfer speed too), and with the deliberate press ``press_m`` added;
clearance, standoff and end TCP poses inside the workspace box; a straight approach (one orientation,
travel along the gel axis, the clearance pose on that line).

Outcomes (:class:`TouchOutcome`): ``contact`` (frame and radial depth at rest, deformation, arm
pose), ``no_contact`` (the full travel ran without contact; retracted), ``early_contact`` (contact
on a joint move, on the way to a standoff without a clearance pose, or already at the standoff;
stopped, backed off ``standoff_m`` the way the arm came). A tactile sensor silent for ``sensor_timeout_s`` during a monitored move stops the
arm and raises :class:`TactileSilentError` (during the approach and the press after retracting to
the standoff), and so does one silent for ``frame_timeout_s`` while a reference or capture frame is
awaited; a bad frame does the same with its DataError; a failure at the press or the capture
retracts first; an arm fault propagates without another move. Cancelling the routine stops the arm
first. Frames for the reference and the capture are taken after the arm has arrived or stopped
(waiting at most ``frame_timeout_s``; the arm is at rest then).

Works with any objects that follow the HAL ``Arm`` (with ``move_linear``) and ``TactileSensor``
Protocols; the depth model gives the radial depth of each frame (``touch.depth_model``).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from nbs_edge.config import TouchConfig, WorkspaceBox
from nbs_edge.errors import ArmFaultError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.geometry import rotation_angle
from nbs_edge.hal.readings import TactileFrame
from nbs_edge.touch.candidates import TouchCandidate
from nbs_edge.touch.contact import ContactMeter
from nbs_edge.touch.depth_model import TactileDepth

Status = Literal["contact", "no_contact", "early_contact"]
STOP_REPEAT_S = 0.05
PhaseHook = Callable[[str], None]


class TouchRefusedError(DeviceOperationError):
    """A touch plan broke a safety limit; nothing was sent to the arm."""


class TactileSilentError(DeviceTimeoutError):
    """The tactile sensor sent no frame for ``touch.sensor_timeout_s`` during a touch motion (arm stopped)."""


@dataclass(frozen=True)
class TouchPlan:
    """Standoff and approach-end TCP poses [4, 4], the expected first-contact travel and the approach speed."""

    T_base_tcp_standoff: np.ndarray
    T_base_tcp_end: np.ndarray
    surface_travel_m: float  # distance from the standoff to the expected surface along the approach
    speed_m_s: float
    T_base_tcp_clearance: np.ndarray | None = None  # [4, 4] on the approach line before the standoff
    q_clearance: np.ndarray | None = None  # [7] joints there (else the arm's own IK: move_to_pose)
    q_via: tuple[np.ndarray, ...] = ()  # joint waypoints moved through before the clearance pose

    @classmethod
    def from_candidate(cls, candidate: TouchCandidate, cfg: TouchConfig,
                       q_via: tuple[np.ndarray, ...] = ()) -> TouchPlan:
        return cls(candidate.T_base_tcp_standoff, candidate.T_base_tcp_end, cfg.standoff_m, cfg.approach_speed_m_s,
                   candidate.T_base_tcp_clearance, candidate.q_clearance, tuple(q_via))

    @property
    def travel_m(self) -> float:
        return float(np.linalg.norm(self.T_base_tcp_end[:3, 3] - self.T_base_tcp_standoff[:3, 3]))

    @property
    def overtravel_m(self) -> float:
        """How far the approach would go past the expected surface."""
        return self.travel_m - self.surface_travel_m

    @property
    def approach(self) -> np.ndarray:
        """[3] unit direction of the approach (base frame)."""
        d = self.T_base_tcp_end[:3, 3] - self.T_base_tcp_standoff[:3, 3]
        return d / max(float(np.linalg.norm(d)), 1e-12)


def check_plan(plan: TouchPlan, cfg: TouchConfig, workspace: WorkspaceBox, max_cartesian_speed: float,
               T_tcp_tactile: np.ndarray | None = None) -> None:
    """TouchRefusedError naming the broken limit (module docstring); nothing has been sent yet."""
    for name in ("T_base_tcp_standoff", "T_base_tcp_end"):
        T = np.asarray(getattr(plan, name), dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise TouchRefusedError(f"touch refused: {name} is not a finite 4x4 pose")
    if plan.travel_m <= 0 or plan.surface_travel_m < 0:
        raise TouchRefusedError(f"touch refused: approach of {plan.travel_m:.4f} m with the surface expected "
                                f"{plan.surface_travel_m:.4f} m along it")
    if plan.overtravel_m > cfg.max_overtravel_m + 1e-9:
        raise TouchRefusedError(f"touch refused: the approach goes {plan.overtravel_m * 1e3:.1f} mm past the expected "
                                f"surface, touch.max_overtravel_m is {cfg.max_overtravel_m * 1e3:.1f} mm")
    cap = min(cfg.max_speed_m_s, max_cartesian_speed)
    if not (math.isfinite(plan.speed_m_s) and 0 < plan.speed_m_s <= cap + 1e-12):
        raise TouchRefusedError(f"touch refused: approach speed {plan.speed_m_s} m/s outside (0, {cap}] m/s")
    press = cfg.contact_threshold + plan.speed_m_s * cfg.reaction_time_s
    if press > cfg.max_press_depth_m + 1e-12:
        raise TouchRefusedError(f"touch refused: at {plan.speed_m_s} m/s the press may reach {press * 1e3:.2f} mm "
                                f"before the arm stops ({cfg.reaction_time_s} s), touch.max_press_depth_m is "
                                f"{cfg.max_press_depth_m * 1e3:.2f} mm")
    if press + cfg.press_m > cfg.max_press_depth_m + 1e-12:
        raise TouchRefusedError(f"touch refused: the press of touch.press_m {cfg.press_m * 1e3:.2f} mm after a stop at "
                                f"up to {press * 1e3:.2f} mm may reach {(press + cfg.press_m) * 1e3:.2f} mm, "
                                f"touch.max_press_depth_m is {cfg.max_press_depth_m * 1e3:.2f} mm")
    if plan.T_base_tcp_clearance is not None:
        _check_clearance(plan, cfg, cap)
    R0, R1 = plan.T_base_tcp_standoff[:3, :3], plan.T_base_tcp_end[:3, :3]
    if rotation_angle(R0.T @ R1) > 1e-6:
        raise TouchRefusedError("touch refused: the approach would turn the tool (standoff and end orientations differ)")
    if T_tcp_tactile is not None:
        axis = (plan.T_base_tcp_standoff @ np.asarray(T_tcp_tactile, dtype=np.float64))[:3, 2]
        if float(axis @ plan.approach) < 1 - 1e-6:
            raise TouchRefusedError("touch refused: the approach does not run along the gel axis")
    lo, hi = np.asarray(workspace.min_xyz), np.asarray(workspace.max_xyz)
    named = [("standoff", plan.T_base_tcp_standoff), ("approach end", plan.T_base_tcp_end)]
    named += [("clearance", plan.T_base_tcp_clearance)] if plan.T_base_tcp_clearance is not None else []
    for name, T in named:
        p = T[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise TouchRefusedError(f"touch refused: {name} TCP {np.round(p, 4).tolist()} outside the workspace box "
                                    f"{lo.tolist()}..{hi.tolist()}")


def _check_clearance(plan: TouchPlan, cfg: TouchConfig, cap: float) -> None:
    """The clearance pose: finite, the standoff's orientation, on the approach line before it; the transfer
    speed within the caps and its worst-case press within ``max_press_depth_m``."""
    T = np.asarray(plan.T_base_tcp_clearance, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise TouchRefusedError("touch refused: T_base_tcp_clearance is not a finite 4x4 pose")
    if rotation_angle(T[:3, :3].T @ plan.T_base_tcp_standoff[:3, :3]) > 1e-6:
        raise TouchRefusedError("touch refused: the clearance and standoff orientations differ")
    d = plan.T_base_tcp_standoff[:3, 3] - T[:3, 3]
    if np.linalg.norm(d) > 1e-9 and float(d @ plan.approach) < (1 - 1e-6) * float(np.linalg.norm(d)):
        raise TouchRefusedError("touch refused: the clearance pose is not on the approach line before the standoff")
    v = cfg.transfer_speed_m_s
    if not (math.isfinite(v) and 0 < v <= cap + 1e-12):
        raise TouchRefusedError(f"touch refused: transfer speed {v} m/s outside (0, {cap}] m/s")
    press = cfg.contact_threshold + v * cfg.reaction_time_s
    if press > cfg.max_press_depth_m + 1e-12:
        raise TouchRefusedError(f"touch refused: at the transfer speed {v} m/s an unexpected contact may press "
                                f"{press * 1e3:.2f} mm, touch.max_press_depth_m is {cfg.max_press_depth_m * 1e3:.2f} mm")


@dataclass
class TouchOutcome:
    """What one guarded touch did."""

    status: Status
    reference: TactileFrame  # no-contact frame (at the standoff, else at the start)
    reference_depth: np.ndarray  # [H, W] its radial depth
    frame: TactileFrame | None = None  # at rest in contact
    radial_depth: np.ndarray | None = None  # [H, W]
    deformation_m: float = 0.0  # at capture (the largest seen for early contact)
    T_base_tcp: np.ndarray | None = None  # arm pose at capture / where it stopped
    travel_m: float = 0.0  # along the approach from the standoff where the arm stopped
    contact_travel_m: float = 0.0  # ... where the approach stopped at contact (before the press)
    press_limit_exceeded: bool = False
    events: list[str] = field(default_factory=list)


@dataclass
class _Contact:
    frame: TactileFrame
    radial: np.ndarray
    deformation: float


class GuardedTouch:
    """One guarded touch with an arm, a tactile sensor and a depth model (module docstring)."""

    def __init__(self, arm: Any, tactile: Any, depth: TactileDepth, cfg: TouchConfig, workspace: WorkspaceBox,
                 max_cartesian_speed: float, move_timeout_s: float = 30.0, T_tcp_tactile: np.ndarray | None = None,
                 on_phase: PhaseHook | None = None) -> None:
        self.arm, self.tactile, self.depth, self.cfg = arm, tactile, depth, cfg
        self.workspace, self.max_cartesian_speed = workspace, max_cartesian_speed
        self.move_timeout_s = move_timeout_s
        self.T_tcp_tactile = T_tcp_tactile
        self.on_phase = on_phase

    def _phase(self, name: str) -> None:
        if self.on_phase is not None:
            self.on_phase(name)

    def _linear_timeout(self, distance: float, speed: float) -> float:
        return 1.5 * distance / speed + self.cfg.move_timeout_margin_s

    async def run(self, plan: TouchPlan) -> TouchOutcome:
        check_plan(plan, self.cfg, self.workspace, self.max_cartesian_speed, self.T_tcp_tactile)
        cfg = self.cfg
        start = (await self.arm.state()).T_base_tcp
        first = await self._read(cfg.frame_timeout_s)
        meter0 = ContactMeter(self.depth, first, cfg)
        early = await self._to_standoff(plan, meter0, start)
        if isinstance(early, TouchOutcome):
            return early
        if early is not None:  # on the straight way in: the surface is nearer than expected; a touch all the same
            return await self._touch_from(plan, meter0, early, via_standoff=False,
                                          note=f"contact {cfg.standoff_m * 1e3:.0f}+ mm before the expected surface, "
                                               "on the way in to the standoff")
        reference = await self._frame_after(time.monotonic_ns())
        deformation, radial = await asyncio.to_thread(meter0.measure, reference)
        if deformation > cfg.contact_threshold:
            return await self._early(_Contact(reference, radial, deformation), meter0, None, plan,
                                     "contact at the standoff pose")
        meter = ContactMeter(self.depth, reference, cfg)
        self._phase("approach")
        timeout = self._linear_timeout(plan.travel_m, plan.speed_m_s)
        hit = await self._monitored(self.arm.move_linear(plan.T_base_tcp_end, plan.speed_m_s, timeout), meter,
                                    plan.T_base_tcp_standoff)
        return await self._touch_from(plan, meter, hit)

    async def _touch_from(self, plan: TouchPlan, meter: ContactMeter, hit: _Contact | None, via_standoff: bool = True,
                          note: str | None = None) -> TouchOutcome:
        """After the monitored way in stopped (``hit``) or ran out: press, capture, then retract (always)."""
        out = TouchOutcome("no_contact", meter.reference, meter.reference_depth, events=[note] if note else [])
        try:  # whatever the press or the capture meets (a silent sensor, a bad frame), the arm retracts
            if hit is None:
                out.events.append(f"no contact within {plan.travel_m * 1e3:.1f} mm of travel")
            else:
                out.contact_travel_m = await self._travel(plan)
                await self._press(plan, meter)
                await self._capture(out, meter, hit, plan)
        finally:
            await self._retract(plan, via_standoff)
        return out

    async def _to_standoff(self, plan: TouchPlan, meter: ContactMeter, start: np.ndarray
                           ) -> TouchOutcome | _Contact | None:
        """Via poses and the clearance pose (joint space), then straight in to the standoff; or straight to the
        standoff pose. An early-contact outcome (backed off) when the monitor saw contact on a joint move (or
        on the way to the standoff without a clearance pose); the contact (arm stopped) when it saw it on
        the straight way in from the clearance pose; None at the standoff."""
        if plan.T_base_tcp_clearance is None:
            self._phase("standoff")
            early = await self._monitored(self.arm.move_to_pose(plan.T_base_tcp_standoff, self.move_timeout_s),
                                          meter, None)
            return None if early is None else await self._early(early, meter, start, plan,
                                                                "contact during the standoff move")
        self._phase("clearance")
        targets = [("joints", q) for q in (*plan.q_via, plan.q_clearance) if q is not None]
        if plan.q_clearance is None:
            targets.append(("pose", plan.T_base_tcp_clearance))
        for kind, target in targets:
            move = (self.arm.move_joints(target, self.move_timeout_s) if kind == "joints"
                    else self.arm.move_to_pose(target, self.move_timeout_s))
            early = await self._monitored(move, meter, None)
            if early is not None:
                return await self._early(early, meter, start, plan, "contact during the move to the clearance pose")
        self._phase("standoff")
        d = float(np.linalg.norm(plan.T_base_tcp_standoff[:3, 3] - plan.T_base_tcp_clearance[:3, 3]))
        v = self.cfg.transfer_speed_m_s
        return await self._monitored(self.arm.move_linear(plan.T_base_tcp_standoff, v, self._linear_timeout(d, v)),
                                     meter, None)

    async def _travel(self, plan: TouchPlan) -> float:
        """How far along the approach from the standoff the TCP is now."""
        now = (await self.arm.state()).T_base_tcp
        return float((now[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) @ plan.approach)

    async def _press(self, plan: TouchPlan, meter: ContactMeter) -> None:
        """Press ``press_m`` further, never past the approach end nor (from the deformation at rest, with the
        press's own reaction travel) beyond ``max_press_depth_m``; the monitor stops it before that too."""
        cfg = self.cfg
        if cfg.press_m <= 0:
            return
        at_rest, _ = await asyncio.to_thread(meter.measure, await self._frame_after(time.monotonic_ns()))
        limit = cfg.max_press_depth_m - cfg.press_speed_m_s * cfg.reaction_time_s
        d = min(cfg.press_m, plan.travel_m - await self._travel(plan), limit - at_rest)
        if d <= 1e-5:
            return
        self._phase("press")
        target = (await self.arm.state()).T_base_tcp.copy()
        target[:3, 3] += d * plan.approach
        await self._monitored(self.arm.move_linear(target, cfg.press_speed_m_s,
                                                   self._linear_timeout(d, cfg.press_speed_m_s)),
                              meter, plan.T_base_tcp_standoff, threshold=limit)

    async def _capture(self, out: TouchOutcome, meter: ContactMeter, hit: _Contact, plan: TouchPlan) -> None:
        """Frame, radial depth, deformation and arm pose at rest in contact, into ``out``."""
        cfg = self.cfg
        self._phase("capture")
        state = await self.arm.state()
        frame = await self._frame_after(time.monotonic_ns())
        deformation, radial = await asyncio.to_thread(meter.measure, frame)
        out.frame, out.radial_depth, out.deformation_m, out.T_base_tcp = frame, radial, deformation, state.T_base_tcp
        out.travel_m = float((state.T_base_tcp[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) @ plan.approach)
        if deformation > cfg.contact_threshold:
            out.status = "contact"
        else:
            out.events.append(f"contact seen at {hit.deformation * 1e3:.2f} mm lost at rest "
                              f"({deformation * 1e3:.2f} mm)")
        if deformation > cfg.max_press_depth_m:
            out.press_limit_exceeded = True
            out.events.append(f"press {deformation * 1e3:.2f} mm beyond touch.max_press_depth_m "
                              f"{cfg.max_press_depth_m * 1e3:.2f} mm")

    async def _retract(self, plan: TouchPlan, via_standoff: bool = True) -> None:
        """Back to the standoff (unless the touch was before it), then out to the clearance pose (if any)."""
        self._phase("retract")
        if via_standoff or plan.T_base_tcp_clearance is None:
            await self._linear_to(plan.T_base_tcp_standoff, self.cfg.retract_speed_m_s)
        if plan.T_base_tcp_clearance is not None:
            await self._linear_to(plan.T_base_tcp_clearance, self.cfg.retract_speed_m_s if not via_standoff
                                  else self.cfg.transfer_speed_m_s)

    async def _linear_to(self, T: np.ndarray, speed: float) -> None:
        now = (await self.arm.state()).T_base_tcp
        d = float(np.linalg.norm(now[:3, 3] - T[:3, 3]))
        if d > 1e-5:
            await self.arm.move_linear(T, speed, self._linear_timeout(d, speed))

    async def _early(self, contact: _Contact, meter: ContactMeter, came_from: np.ndarray | None, plan: TouchPlan,
                     what: str, max_back_m: float | None = None) -> TouchOutcome:
        """Back off ``max_back_m`` (default ``standoff_m``; the way the arm came, at most to where it came from,
        else against the approach) and report early contact."""
        self._phase("retract")
        now = (await self.arm.state()).T_base_tcp
        back = self.cfg.standoff_m if max_back_m is None else max_back_m
        away = -plan.approach if came_from is None else came_from[:3, 3] - now[:3, 3]
        dist = min(back, float(np.linalg.norm(away))) if came_from is not None else back
        out = TouchOutcome("early_contact", meter.reference, meter.reference_depth, contact.frame, contact.radial,
                           contact.deformation, now, events=[f"{what} ({contact.deformation * 1e3:.2f} mm)"])
        if dist > 1e-5:
            target = now.copy()
            target[:3, 3] += dist * away / np.linalg.norm(away)
            await self.arm.move_linear(target, self.cfg.retract_speed_m_s,
                                       self._linear_timeout(dist, self.cfg.retract_speed_m_s))
        return out

    async def _read(self, timeout_s: float) -> TactileFrame:
        """The next tactile frame; TactileSilentError when none comes within ``timeout_s`` (arm at rest)."""
        try:
            return await self.tactile.read(timeout_s)
        except DeviceTimeoutError as exc:
            raise TactileSilentError(f"tactile '{getattr(self.tactile, 'device_id', 'tactile')}': no frame for "
                                     f"{timeout_s:.2f} s with the arm at rest") from exc

    async def _frame_after(self, t_ns: int) -> TactileFrame:
        """The first frame that arrived at or after ``t_ns`` (monotonic), each wait bounded by ``frame_timeout_s``."""
        while True:
            frame = await self._read(self.cfg.frame_timeout_s)
            if frame.provenance.t_host_ns >= t_ns:
                return frame

    async def _watch(self, meter: ContactMeter, threshold: float, stop: asyncio.Event) -> _Contact:
        """Read and measure frames until one is deformed past ``threshold``; ends (cancelled) once ``stop`` is set,
        even when a read swallowed the cancellation."""
        while True:
            frame = await self.tactile.read(self.cfg.sensor_timeout_s)
            if stop.is_set():
                raise asyncio.CancelledError
            deformation, radial = await asyncio.to_thread(meter.measure, frame)
            if deformation > threshold:
                return _Contact(frame, radial, deformation)

    async def _monitored(self, move: Coroutine[Any, Any, Any], meter: ContactMeter,
                         back_to: np.ndarray | None, threshold: float | None = None) -> _Contact | None:
        """Run ``move`` under the contact monitor (deformation above ``threshold``, default the contact threshold):
        the contact (arm stopped), or None when the move ended first. When the monitor fails (silent sensor,
        bad frame) the arm is stopped, moved back to ``back_to`` (if given) and the error raised."""
        move_task = asyncio.ensure_future(move)
        stop = asyncio.Event()
        watch = asyncio.ensure_future(self._watch(meter, self.cfg.contact_threshold if threshold is None
                                                  else threshold, stop))
        try:
            done, _ = await asyncio.wait({move_task, watch}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            await asyncio.shield(self._stop_and_reap(move_task, watch, stop))
            raise
        if watch not in done:
            await _cancel_until_done(watch, stop)  # (a monitor that failed just as the move ended: ignored)
            move_task.result()  # the move's own error (fault, refusal, timeout) propagates
            return None
        await self._stop_and_reap(move_task, None)
        exc = watch.exception()
        if exc is None:
            return watch.result()
        if back_to is not None:
            await self._back_after_failure(back_to)
        if isinstance(exc, DeviceTimeoutError):
            raise TactileSilentError(f"tactile '{meter.sensor}': no frame for {self.cfg.sensor_timeout_s:.2f} s "
                                     f"during a touch motion; arm stopped") from exc
        raise exc

    async def _stop_and_reap(self, move_task: asyncio.Future, watch: asyncio.Future | None,
                             stop: asyncio.Event | None = None) -> None:
        """Stop the arm until the move has ended (a stop that reaches the arm while the move is still being
        planned or sent may be lost, so it is repeated every ``STOP_REPEAT_S``), then collect the move: an
        arm fault is raised; the stop's own error is expected."""
        try:
            await self.arm.stop()
            while not move_task.done():
                await asyncio.wait({move_task}, timeout=STOP_REPEAT_S)
                if not move_task.done():
                    await self.arm.stop()
        finally:
            if watch is not None:
                await _cancel_until_done(watch, stop)
            results = await asyncio.gather(move_task, return_exceptions=True)
        if isinstance(results[0], ArmFaultError):
            raise results[0]

    async def _back_after_failure(self, back_to: np.ndarray) -> None:
        """After a monitor failure: move back to where the monitored move started, when not in fault."""
        now = (await self.arm.state()).T_base_tcp
        d = float(np.linalg.norm(now[:3, 3] - back_to[:3, 3]))
        if d > 1e-5:
            await self.arm.move_linear(back_to, self.cfg.retract_speed_m_s,
                                       self._linear_timeout(d, self.cfg.retract_speed_m_s))


async def _cancel_until_done(task: asyncio.Future, stop: asyncio.Event | None = None) -> None:
    """Set ``stop`` (the monitor ends after its next read) and cancel ``task`` until it has ended; collect it.
    Python 3.11's ``asyncio.wait_for`` (inside a device read) swallows a cancellation that arrives as its read
    completes, and the monitor would then read on."""
    if stop is not None:
        stop.set()
    while not task.done():
        task.cancel()
        await asyncio.wait({task}, timeout=STOP_REPEAT_S)
    await asyncio.gather(task, return_exceptions=True)


async def guarded_touch(arm: Any, tactile: Any, depth: TactileDepth, plan: TouchPlan, cfg: TouchConfig,
                        workspace: WorkspaceBox, max_cartesian_speed: float, **kw: Any) -> TouchOutcome:
    """One guarded touch (module docstring); ``kw``: move_timeout_s, T_tcp_tactile, on_phase."""
    return await GuardedTouch(arm, tactile, depth, cfg, workspace, max_cartesian_speed, **kw).run(plan)
