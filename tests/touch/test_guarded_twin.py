"""The guarded touch on the twins (SimArm + SimTactile from registry.create, one shared context):
a box on the table, touched from above."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from nbs_edge import registry
from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse
from nbs_edge.sims import meshes
from nbs_edge.sims.scenes import Scene, SceneObject, Texture, cell_objects
from nbs_edge.sims.world import CONTEXT_KEY, SimWorld
from nbs_edge.touch.candidates import TouchPlanner
from nbs_edge.touch.guarded import (
    STOP_REPEAT_S,
    GuardedTouch,
    TactileSilentError,
    TouchPlan,
    TouchRefusedError,
)
from nbs_edge.touch.measure import measure_touch
from tests.sims.conftest import kinematics

TOP = 0.08  # box top (m)
XY = (0.5, 0.0)


def cfg_for_touch() -> NbsConfig:
    cfg = NbsConfig()
    cfg.tactile.type = "sim"
    cfg.sim.move_speed_scale = 4.0  # quick standoff moves; move_linear keeps its commanded speed
    cfg.sim.state_rate_hz = 100.0
    cfg.touch.retract_speed_m_s = 0.04
    cfg.touch.sensor_timeout_s = 0.6  # the twin's frames lag on a loaded 2-core machine; the silence test sets 0.25
    return cfg


def box_scene(cfg: NbsConfig) -> Scene:
    v, f = meshes.box((0.1, 0.1, TOP), (XY[0], XY[1], TOP / 2))
    box = SceneObject("box", 10, v, f, Texture("solid", ((0.7, 0.3, 0.2),)), is_target=True, smooth_shading=False)
    return Scene("box", 0, [*cell_objects(0), box], np.array([XY[0], XY[1], TOP / 2]))


class Rig:
    def __init__(self) -> None:
        self.cfg = cfg_for_touch()
        self.context = {"gen3_kinematics": kinematics()}
        self.world = self.context[CONTEXT_KEY] = SimWorld(self.cfg, box_scene(self.cfg))
        self.arm = registry.create("arm", self.cfg, self.context)
        self.tactile = registry.create("tactile", self.cfg, self.context)
        self.planner = TouchPlanner.from_config(self.cfg, kinematics())
        self.phases: list[str] = []

    def plan(self, surface_z: float, **kw) -> TouchPlan:
        """A touch straight down at a surface expected at ``surface_z`` (the real top is at TOP)."""
        _, standoff, end = self.planner.poses(np.array([XY[0], XY[1], surface_z]), np.array([0.0, 0.0, 1.0]), 0.0)
        base = {"surface_travel_m": self.cfg.touch.standoff_m, "speed_m_s": self.cfg.touch.approach_speed_m_s}
        return TouchPlan(standoff, end, **{**base, **kw})

    def touch(self, hook=None) -> GuardedTouch:
        def on_phase(name: str) -> None:
            self.phases.append(name)
            if hook is not None:
                hook(name)

        a = self.cfg.arm
        return GuardedTouch(self.arm, self.tactile, self.tactile.depth_model(), self.cfg.touch, a.workspace,
                            a.max_cartesian_speed_m_s, self.cfg.supervisor.budgets.move_timeout_s,
                            np.asarray(self.cfg.hand_eye.T_tcp_tactile),
                            on_phase)

    def gel_press(self) -> float:
        """How far the true gel tip is below the box top (m; negative: above it)."""
        T = self.world.T_base_sensor
        return TOP - (T[2, 3] - self.cfg.touch.gel_radius_m)


def run(coro, timeout: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


def test_touch_stops_within_2_mm_of_first_contact_and_measures_the_top():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            plan = rig.plan(TOP)
            presses: list[float] = []

            def hook(name):
                if name in ("press", "capture", "retract"):
                    presses.append(rig.gel_press())

            out = await rig.touch(hook).run(plan)
            return plan, out, presses, (await rig.arm.state()).T_base_tcp

    plan, out, presses, final = run(scenario())
    assert out.status == "contact", out.events
    assert rig.phases == ["standoff", "approach", "press", "capture", "retract"]
    # first contact is at the planned surface travel (flat top); the approach stopped at most 2 mm later
    overshoot = out.contact_travel_m - plan.surface_travel_m
    assert 0.0 < overshoot <= 0.002, overshoot
    assert 0.0 < presses[0] <= 0.002 and abs(presses[0] - overshoot) < 2e-4  # the twin agrees
    # then the deliberate press of touch.press_m, and the capture at rest there
    press = rig.cfg.touch.press_m
    assert abs(out.travel_m - out.contact_travel_m - press) < 3e-4
    assert abs(presses[1] - presses[0] - press) < 3e-4
    assert out.deformation_m > press and not out.press_limit_exceeded
    assert np.linalg.norm(final[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) < 1e-3  # retracted
    # the measured touch: the box top, seen by the touch camera as a flat surface
    T_base_sensor = out.T_base_tcp @ np.asarray(rig.cfg.hand_eye.T_tcp_tactile)
    m = measure_touch(out.radial_depth, out.reference_depth, rig.tactile.camera, T_base_sensor, rig.cfg.touch)
    assert m.valid.sum() > 0  # (the contact patch grows with the press, ~1 mm here)
    assert abs(np.median(m.contact_points_base[:, 2]) - TOP) < 5e-4
    expected = rig.cfg.touch.camera_offset_m + (T_base_sensor[2, 3] - TOP)
    assert abs(np.median(m.depth[m.valid]) - expected) < 5e-4


def test_no_contact_within_the_travel_retracts_and_reports():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            plan = rig.plan(TOP + 0.035)  # the surface is 3.5 cm further than expected: out of reach
            out = await rig.touch().run(plan)
            return plan, out, (await rig.arm.state()).T_base_tcp

    plan, out, final = run(scenario())
    assert out.status == "no_contact" and out.frame is None and "no contact" in out.events[0]
    assert np.linalg.norm(final[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) < 1e-3
    assert rig.phases == ["standoff", "approach", "retract"]


def test_contact_during_the_standoff_move_stops_and_backs_off():
    rig = Rig()
    rig.arm.joint_speed = rig.arm.joint_speed / rig.cfg.sim.move_speed_scale  # Gen3 speeds: frames come mid-move

    async def scenario():
        async with rig.arm, rig.tactile:
            plan = rig.plan(TOP - 0.03)  # the surface is 3 cm closer: the standoff pose is inside the box
            out = await rig.touch().run(plan)
            touching = (await asyncio.to_thread(rig.world.touch)).in_contact
            return plan, out, touching

    plan, out, touching = run(scenario())
    assert out.status == "early_contact" and "standoff move" in out.events[0]
    assert rig.phases == ["standoff", "retract"] and not touching
    assert out.deformation_m > rig.cfg.touch.contact_threshold


def test_silent_sensor_stops_the_arm_within_the_timeout():
    rig = Rig()
    rig.cfg.touch.sensor_timeout_s = 0.25  # the default
    states: list = []

    async def scenario():
        async with rig.arm, rig.tactile:
            plan = rig.plan(TOP)
            silence: list[asyncio.Task] = []

            async def silent_once_moving():
                while plan.T_base_tcp_standoff[2, 3] - (await rig.arm.read(2.0)).T_base_tcp[2, 3] < 1e-3:
                    pass
                rig.tactile.go_silent()

            def hook(name):
                if name == "approach":
                    silence.append(asyncio.ensure_future(silent_once_moving()))

            async def record():
                while True:
                    states.append(await rig.arm.read(1.0))

            rec = asyncio.create_task(record())
            with pytest.raises(TactileSilentError, match="no frame"):
                await rig.touch(hook).run(plan)
            last_frame = rig.tactile.last_frame_t  # (closing wakes the held worker)
            rec.cancel()
            return plan, (await rig.arm.state()).T_base_tcp, last_frame

    plan, final, last_frame = run(scenario())
    depth = np.array([plan.T_base_tcp_standoff[2, 3] - s.T_base_tcp[2, 3] for s in states])
    deepest = int(np.argmax(depth))
    t_stop = states[deepest].provenance.t_host_ns * 1e-9  # it went back up from there
    silent_for = t_stop - last_frame
    assert 0.001 < depth[deepest] < plan.surface_travel_m  # it moved, and never reached the box
    assert 0.2 < silent_for <= rig.cfg.touch.sensor_timeout_s + 0.1, silent_for
    assert np.linalg.norm(final[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) < 1e-3  # and went back


class FirstStopLost:
    """An arm whose first stop() never arrives (as when it reaches the controller before the move)."""

    def __init__(self, arm):
        self.arm, self.stops = arm, 0

    async def stop(self):
        self.stops += 1
        if self.stops > 1:
            await self.arm.stop()

    def __getattr__(self, name):
        return getattr(self.arm, name)


def test_a_lost_stop_is_repeated_until_the_arm_stops():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            arm = FirstStopLost(rig.arm)
            a = rig.cfg.arm
            guard = GuardedTouch(arm, rig.tactile, rig.tactile.depth_model(), rig.cfg.touch, a.workspace,
                                 a.max_cartesian_speed_m_s)
            plan = rig.plan(TOP)
            out = await guard.run(plan)
            return plan, out, arm.stops

    plan, out, stops = run(scenario())
    assert stops >= 2 and out.status == "contact"
    # at most one repeat period (STOP_REPEAT_S at the approach speed) later than a direct stop
    assert 0.0 < out.contact_travel_m - plan.surface_travel_m <= 0.002 + STOP_REPEAT_S * plan.speed_m_s + 5e-4
    assert not out.press_limit_exceeded  # the press after the late stop is shortened to stay within the limit


class Spy:
    """Wraps a device; any call of the named methods is recorded."""

    def __init__(self, dev, names):
        self.dev, self.calls = dev, []
        for n in names:
            setattr(self, n, self._spy(n))

    def _spy(self, name):
        async def call(*a, **k):
            self.calls.append(name)
            return await getattr(self.dev, name)(*a, **k)
        return call

    def __getattr__(self, name):
        return getattr(self.dev, name)


def test_a_press_beyond_max_overtravel_is_refused_before_anything_is_sent():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            arm = Spy(rig.arm, ["move_to_pose", "move_linear", "move_joints", "stop", "state"])
            tactile = Spy(rig.tactile, ["read"])
            a = rig.cfg.arm
            guard = GuardedTouch(arm, tactile, rig.tactile.depth_model(), rig.cfg.touch, a.workspace,
                                 a.max_cartesian_speed_m_s)
            q0 = rig.arm.joint_positions
            ok = rig.plan(TOP)
            deep_end = ok.T_base_tcp_end.copy()
            deep_end[2, 3] -= 0.005  # 15 mm past the surface, max_overtravel_m is 10 mm
            cases = {
                "past the expected surface": TouchPlan(ok.T_base_tcp_standoff, deep_end, ok.surface_travel_m, 0.01),
                "approach speed": TouchPlan(ok.T_base_tcp_standoff, ok.T_base_tcp_end, ok.surface_travel_m, 0.3),
                "press may reach": TouchPlan(ok.T_base_tcp_standoff, ok.T_base_tcp_end, ok.surface_travel_m, 0.05),
            }
            tilted = ok.T_base_tcp_end.copy()
            tilted[:3, :3] = tilted[:3, :3] @ np.array([[1, 0, 0], [0, 0.995, -0.0998], [0, 0.0998, 0.995]])
            cases["turn the tool"] = TouchPlan(ok.T_base_tcp_standoff, tilted, ok.surface_travel_m, 0.01)
            box = rig.cfg.arm.workspace.model_copy(update={"max_xyz": (0.9, 0.9, 0.12)})
            for needle, plan in cases.items():
                with pytest.raises(TouchRefusedError, match=needle):
                    await guard.run(plan)
            with pytest.raises(TouchRefusedError, match="workspace"):
                await GuardedTouch(arm, tactile, rig.tactile.depth_model(), rig.cfg.touch, box, 0.25).run(ok)
            assert arm.calls == [] and tactile.calls == [] and np.array_equal(rig.arm.joint_positions, q0)

    run(scenario())


def test_plan_from_the_planner_has_the_configured_overtravel():
    rig = Rig()
    plan = rig.plan(TOP)
    assert plan.overtravel_m == pytest.approx(rig.cfg.touch.max_overtravel_m)
    assert np.allclose(plan.approach, [0, 0, -1])
    gel = plan.T_base_tcp_standoff @ np.asarray(rig.cfg.hand_eye.T_tcp_tactile)
    assert gel[2, 3] - rig.cfg.touch.gel_radius_m == pytest.approx(TOP + rig.cfg.touch.standoff_m)
    assert np.allclose(inverse(plan.T_base_tcp_standoff) @ plan.T_base_tcp_end,
                       np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.03], [0, 0, 0, 1]]), atol=1e-12)


class NanAfter:
    """A depth model that starts returning NaN once ``bad`` is set (a network failing mid-touch)."""

    def __init__(self, model):
        self.model, self.bad = model, False
        self.needs_reference = model.needs_reference

    def predict(self, frame, reference=None):
        d = self.model.predict(frame, reference)
        return np.full_like(d, np.nan) if self.bad else d


def test_a_bad_frame_at_the_capture_retracts_before_the_error():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            depth = NanAfter(rig.tactile.depth_model())

            def hook(name):
                if name == "capture":
                    depth.bad = True

            a = rig.cfg.arm
            guard = GuardedTouch(rig.arm, rig.tactile, depth, rig.cfg.touch, a.workspace, a.max_cartesian_speed_m_s,
                                 on_phase=hook)
            plan = rig.plan(TOP)
            with pytest.raises(DataError, match="NaN"):
                await guard.run(plan)
            return plan, (await rig.arm.state()).T_base_tcp, (await asyncio.to_thread(rig.world.touch)).in_contact

    plan, final, touching = run(scenario())
    assert np.linalg.norm(final[:3, 3] - plan.T_base_tcp_standoff[:3, 3]) < 1e-3 and not touching


def test_a_sensor_silent_at_rest_is_a_tactile_silent_error_before_any_motion():
    rig = Rig()

    async def scenario():
        async with rig.arm, rig.tactile:
            q0 = rig.arm.joint_positions.copy()
            rig.tactile.go_silent()
            await asyncio.sleep(0.1)
            with pytest.raises(TactileSilentError, match="at rest"):
                await rig.touch().run(rig.plan(TOP))
            return q0, rig.arm.joint_positions

    q0, q1 = run(scenario())
    assert np.allclose(q0, q1)
