"""SimWorld: the one simulated cell shared by the sim devices of a run (registry ``context["sim_world"]``).

It holds the scene, its renderer and the sensor models, and the arm's current TCP pose (the
SimArm writes it, or the Kortex twin's arm supplies it as a pose source; the SimCamera and
SimTactile render from it). Frames are deterministic: the
noise of frame ``seq`` is drawn from ``(scene.seed, seq)``, so a capture can be reproduced live.

Calibration twins: the camera renders from the *true* hand-eye ``sim.T_tcp_camera_true`` (default:
the nominal ``hand_eye.T_tcp_camera``) through a lens with ``sim.camera_distortion``, while frames
report the pose the runtime believes (arm pose times the nominal hand-eye, plus pose noise).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, inverse, look_at
from nbs_edge.hal.readings import Provenance, RgbdFrame
from nbs_edge.sims.renderer import Renderer, RenderResult, check_pose
from nbs_edge.sims.scenes import Scene, scene_from_config
from nbs_edge.sims.sensors import (
    PoseNoise,
    RgbdSensorModel,
    SimMaskGenerator,
    SimMonoDepth,
    SimTactileModel,
    TactileReading,
    ViewTruth,
    view_seed,
)

CONTEXT_KEY = "sim_world"
_CAMERA_STREAM = 0xCA3E


@dataclass(frozen=True, eq=False)
class SimView:
    """A measured frame and its ground truth: the exact render at the true pose and the prior-sim truth."""

    frame: RgbdFrame  # sensor colour/depth, *reported* (noisy) pose
    truth: RenderResult  # exact render at T_base_camera_true
    T_base_camera_true: np.ndarray  # [4, 4]
    view: ViewTruth  # for SimMonoDepth / SimMaskGenerator

    def truth_frame(self) -> RgbdFrame:
        """The clean ground-truth frame (exact colour and depth, true pose), same provenance."""
        return RgbdFrame(self.truth.color, self.truth.depth, self.frame.intrinsics, self.frame.provenance,
                         self.T_base_camera_true.copy())


def sim_intrinsics(cfg: NbsConfig) -> PinholeCamera:
    """The sim camera: cfg.camera.width x height, horizontal FOV cfg.sim.camera_fov_deg, centred,
    lens distortion cfg.sim.camera_distortion."""
    cam = PinholeCamera.from_fov(cfg.camera.width, cfg.camera.height, cfg.sim.camera_fov_deg)
    return replace(cam, dist=tuple(float(d) for d in cfg.sim.camera_distortion)) if cfg.sim.camera_distortion \
        else cam


def start_camera_pose(scene: Scene, radius: float = 0.4, polar_deg: float = 30.0) -> np.ndarray:
    """A camera pose (4, 4) looking at the object from the robot's side (used before any move)."""
    c = scene.object_center
    pol = np.deg2rad(polar_deg)
    eye = c + radius * np.array([-np.sin(pol), 0.0, np.cos(pol)])
    return look_at(eye, c)


class SimWorld:
    """Scene + renderer + sensor models + the arm's TCP pose. Thread-safe."""

    def __init__(self, cfg: NbsConfig, scene: Scene | None = None) -> None:
        self.cfg = cfg
        self.scene = scene if scene is not None else scene_from_config(cfg)
        self.renderer = Renderer(self.scene)
        self.rgbd = RgbdSensorModel(cfg.sim.sensor)
        self.pose_noise = PoseNoise(cfg.sim.sensor)
        self.mono = SimMonoDepth(cfg.sim.mono)
        self.masks = SimMaskGenerator(cfg.sim.masks)
        self.tactile = SimTactileModel(cfg.sim.tactile)
        self.camera = sim_intrinsics(cfg)
        self.T_tcp_camera_nominal = np.asarray(cfg.hand_eye.T_tcp_camera, dtype=np.float64)  # what the runtime believes
        self.T_tcp_camera = self.T_tcp_camera_nominal if cfg.sim.T_tcp_camera_true is None else \
            np.asarray(cfg.sim.T_tcp_camera_true, dtype=np.float64)  # what the sim renders from
        # reported = true @ inv(true) @ nominal: the camera pose the runtime computes from the arm's pose
        self._true_to_nominal = None if cfg.sim.T_tcp_camera_true is None else \
            inverse(self.T_tcp_camera) @ self.T_tcp_camera_nominal
        self.T_tcp_sensor = check_pose(np.asarray(cfg.sim.tactile.T_tcp_sensor, dtype=np.float64),
                                       "sim.tactile.T_tcp_sensor")
        self._lock = threading.RLock()
        self._T_base_tcp = start_camera_pose(self.scene) @ inverse(self.T_tcp_camera)
        self._pose_source: Callable[[], np.ndarray] | None = None
        self._cache_key: bytes | None = None
        self._cache: RenderResult | None = None

    @classmethod
    def shared(cls, cfg: NbsConfig, context: dict[str, Any]) -> SimWorld:
        """The run's world: created on first use and kept in ``context[CONTEXT_KEY]``."""
        world = context.get(CONTEXT_KEY)
        if world is None:
            world = context[CONTEXT_KEY] = cls(cfg)
        return world

    # ------------------------------------------------------------------ poses

    @property
    def T_base_tcp(self) -> np.ndarray:
        with self._lock:
            if self._pose_source is not None:
                return check_pose(self._pose_source(), "pose source T_base_tcp").copy()
            return self._T_base_tcp.copy()

    def set_tcp_pose(self, T_base_tcp: np.ndarray) -> None:
        T = check_pose(T_base_tcp, "T_base_tcp")
        with self._lock:
            if self._pose_source is not None:
                raise DataError("sim world: the TCP pose follows an attached arm; it cannot also be set")
            self._T_base_tcp = T.copy()

    def follow(self, pose_source: Callable[[], np.ndarray] | None) -> None:
        """Take the TCP pose [4, 4] from ``pose_source()`` (an arm twin's live pose); None detaches."""
        with self._lock:
            if pose_source is None and self._pose_source is not None:
                self._T_base_tcp = check_pose(self._pose_source(), "pose source T_base_tcp").copy()
            self._pose_source = pose_source

    @property
    def T_base_camera(self) -> np.ndarray:
        """True camera pose = T_base_tcp @ (sim.T_tcp_camera_true or hand_eye.T_tcp_camera)."""
        return self.T_base_tcp @ self.T_tcp_camera

    @property
    def T_base_sensor(self) -> np.ndarray:
        """True tactile-gel pose = T_base_tcp @ sim.tactile.T_tcp_sensor."""
        return self.T_base_tcp @ self.T_tcp_sensor

    # ------------------------------------------------------------------ sensing

    def render_truth(self, T_base_camera: np.ndarray, camera: PinholeCamera | None = None) -> RenderResult:
        """Exact render; the last one is cached (a still camera costs only the sensor noise)."""
        cam = camera or self.camera
        T = check_pose(T_base_camera, "T_base_camera")
        key = T.tobytes() + repr(cam).encode()
        with self._lock:
            if key != self._cache_key or self._cache is None:
                self._cache = self.renderer.render(cam, T)
                self._cache_key = key
            return self._cache

    def frame_rng(self, seq: int) -> np.random.Generator:
        return np.random.default_rng([self.scene.seed, _CAMERA_STREAM, int(seq)])

    def camera_view(self, seq: int, T_base_camera: np.ndarray | None = None, device_id: str = "camera0",
                    provenance: Provenance | None = None) -> SimView:
        """Frame ``seq`` at the true pose (default: the arm's current camera pose), with its ground truth.

        The frame is stamped when its pose is taken (the exposure), before it is rendered: a frame
        whose render ends after a move ended still carries the time its pose was read."""
        prov = provenance or Provenance.now(device_id, int(seq))
        T_true = self.T_base_camera if T_base_camera is None else check_pose(T_base_camera, "T_base_camera")
        truth = self.render_truth(T_true)
        rng = self.frame_rng(seq)
        color = self.rgbd.measure_color(truth, rng)
        depth = self.rgbd.measure_depth(truth, rng)
        T_believed = T_true if self._true_to_nominal is None else T_true @ self._true_to_nominal
        T_reported = self.pose_noise.perturb(T_believed, rng)
        frame = RgbdFrame(color, depth, self.camera, prov, T_reported)
        return SimView(frame, truth, T_true.copy(), ViewTruth.from_render(truth, view_seed(self.scene.seed, seq)))

    def calibration_truth(self) -> dict[str, Any]:
        """What the calibration twins know exactly: true lens, true hand-eye, board pose, tactile gel circle."""
        cam, fe = self.camera, self.tactile.camera
        truth: dict[str, Any] = {
            "intrinsics": {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx,
                           "cy": cam.cy, "dist": list(cam.dist)},
            "T_tcp_camera": self.T_tcp_camera.tolist(), "T_tcp_camera_nominal": self.T_tcp_camera_nominal.tolist(),
            "T_tcp_tactile": self.T_tcp_sensor.tolist(),
            # the gel is the image disc of rays below 90 degrees from the fisheye axis
            "tactile": {"center_px": [fe.cx, fe.cy], "radius_px": float(fe.fx * fe._theta_d(np.pi / 2)),
                        "image_size": [fe.width, fe.height],
                        "fisheye": {"fx": fe.fx, "fy": fe.fy, "cx": fe.cx, "cy": fe.cy, "k": list(fe.k)}},
        }
        if self.scene.board is not None:
            truth["T_base_board"] = self.scene.board.T_base_board.tolist()
            truth["board"] = self.scene.board.spec.to_dict()
        return truth

    def touch(self, T_base_sensor: np.ndarray | None = None) -> TactileReading:
        """The tactile reading at the gel pose (default: the arm's current one)."""
        T = self.T_base_sensor if T_base_sensor is None else T_base_sensor
        with self._lock:
            return self.tactile.sense(self.renderer, T)
