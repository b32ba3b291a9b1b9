"""Synthetic sessions for recording and replay tests (numpy only, no sims)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nbs_edge.config import RecordingConfig
from nbs_edge.geometry import FisheyeCamera, PinholeCamera, compose, look_at, make_pose
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance, RgbdFrame, TactileFrame
from nbs_edge.recording import SessionWriter

CAMERA = PinholeCamera(40, 30, 35.0, 36.0, 19.7, 15.2, (0.05, -0.01, 0.001, -0.002, 0.003))
TACTILE_CAM = FisheyeCamera(24, 20, 10.0, 10.5, 12.0, 10.0, (0.1, 0.01, 0.0, -0.001))
T_TCP_CAMERA = make_pose(np.eye(3), [0.0, 0.05, 0.0])
T0_NS = 10_000_000_000


@dataclass
class Session:
    path: Path
    frames: list[RgbdFrame] = field(default_factory=list)
    arm_states: list[ArmState] = field(default_factory=list)
    tactile: list[TactileFrame] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)


def view_pose(i: int, n: int, radius: float = 0.4) -> np.ndarray:
    """Camera pose T_base_camera of view i of n on a ring looking at (0.5, 0, 0.05)."""
    a = 2 * np.pi * i / n
    eye = np.array([0.5 + radius * np.cos(a), radius * np.sin(a), 0.35 + 0.02 * i])
    return look_at(eye, [0.5, 0.0, 0.05])


def make_frame(rng: np.random.Generator, i: int, T: np.ndarray | None, t_ns: int,
               device_id: str = "camera0", cam: PinholeCamera = CAMERA) -> RgbdFrame:
    color = rng.integers(0, 256, (cam.height, cam.width, 3), dtype=np.uint8)
    depth = (rng.integers(0, 3000, (cam.height, cam.width)) / 1000.0).astype(np.float32)  # whole mm
    depth[0, :3] = 0.0  # no-reading pixels
    return RgbdFrame(color, depth, cam, Provenance(device_id, i, t_ns, t_ns // 2 + 7), T)


def build_session(path: Path, n_views: int = 6, period_ns: int = 100_000_000, seed: int = 0,
                  cfg: RecordingConfig | None = None, arm: bool = True, tactile: bool = True,
                  events: bool = True, camera_id: str = "camera0") -> Session:
    """A posed capture: at each view an arm state, an RGB-D frame (+ pose), a tactile frame, an event."""
    rng = np.random.default_rng(seed)
    s = Session(path)
    with SessionWriter(path, cfg or RecordingConfig()) as w:
        for i in range(n_views):
            t = T0_NS + i * period_ns
            T_base_camera = view_pose(i, n_views)
            T_base_tcp = compose(T_base_camera, np.linalg.inv(T_TCP_CAMERA))
            if arm:
                state = ArmState(rng.uniform(-2, 2, 7), T_base_tcp, ArmMode.IDLE, Provenance("arm0", i, t - 1000))
                w.write_arm_state(state)
                s.arm_states.append(state)
            frame = make_frame(rng, i, T_base_camera, t, camera_id)
            w.write_rgbd(frame, camera_id)
            s.frames.append(frame)
            if tactile:
                img = rng.integers(0, 256, (20, 24, 3), dtype=np.uint8)
                tf = TactileFrame(img, "dt-calib-7", Provenance("tactile0", i, t + 5000), TACTILE_CAM,
                                  make_pose(np.eye(3), [0.1 * i, 0.0, 0.2]))
                w.write_tactile(tf)
                s.tactile.append(tf)
            if events:
                ev = {"kind": "view", "message": f"view {i}", "level": "info", "data": {"i": i, "score": 0.5 * i}}
                w.write_json("/events", ev, t + 10_000)
                s.events.append(ev)
    return s
