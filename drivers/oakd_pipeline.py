"""OAK-D pipeline: a pure plan from config, the depthai graph built from it, group -> arrays.

Graph (depthai 3.x)::

    Camera(CAM_A).requestOutput((w, h), RGB888i, fps) ──────────────────────> Sync["rgb"]
    Camera(CAM_B) ─┐
                   ├─ StereoDepth(preset, depthAlign=CAM_A, outputSize=(w, h)).depth ─> Sync["depth"]
    Camera(CAM_C) ─┘                                               Sync.out -> host queue

``plan_pipeline`` validates everything without depthai; ``add_sync`` works on a host-only
pipeline (``dai.Pipeline(False)``); ``build_pipeline`` needs a device.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field

from nbs_edge.config import CameraConfig, Section, validate_options
from nbs_edge.errors import ConfigError, DataError
from nbs_edge.hal.errors import ProtocolError

StereoPreset = Literal["DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL", "ROBOTICS", "DENSITY", "ACCURACY",
                       "FACE"]


class OakDOptions(Section):
    """``camera.options`` of the oakd backend."""

    color_socket: str = Field("CAM_A", pattern=r"^CAM_[A-J]$", description="colour camera board socket")
    left_socket: str = Field("CAM_B", pattern=r"^CAM_[A-J]$", description="left mono camera socket")
    right_socket: str = Field("CAM_C", pattern=r"^CAM_[A-J]$", description="right mono camera socket")
    stereo_size: tuple[int, int] = Field((640, 400), description="mono camera output (width, height)")
    stereo_preset: StereoPreset = "DEFAULT"
    left_right_check: bool = True
    subpixel: bool = False
    extended_disparity: bool = False
    undistort_color: bool = Field(True, description="ask the device for undistorted colour (pinhole, no dist)")
    sync_threshold_ms: float = Field(10.0, gt=0, description="max colour/depth timestamp difference in a pair")
    queue_size: int = Field(4, gt=0, description="host queue length (older pairs are dropped)")
    frame_timeout_s: float = Field(2.0, gt=0, description="no pair for this long = link lost -> reconnect")
    reconnect_initial_s: float = Field(0.5, gt=0, description="first reconnect back-off")
    reconnect_max_s: float = Field(8.0, gt=0, description="back-off doubles up to this")


@dataclass(frozen=True)
class OakDPlan:
    """Everything the graph needs, validated."""

    width: int
    height: int
    fps: float
    options: OakDOptions

    @property
    def sync_threshold(self) -> datetime.timedelta:
        return datetime.timedelta(milliseconds=self.options.sync_threshold_ms)


def plan_pipeline(cam: CameraConfig) -> OakDPlan:
    """Validate ``camera`` for the OAK-D; ConfigError names the offending dotted key."""
    opts = validate_options(OakDOptions, cam.options, "camera.options", "OAK-D options")
    if cam.width % 16:
        raise ConfigError(f"camera.width: {cam.width} must be a multiple of 16 (depth aligned to colour)")
    if not 1.0 <= cam.fps <= 60.0:
        raise ConfigError(f"camera.fps: {cam.fps} outside the OAK-D stereo range 1..60")
    if len({opts.color_socket, opts.left_socket, opts.right_socket}) != 3:
        raise ConfigError("camera.options: color_socket, left_socket and right_socket must differ")
    half_period_ms = 500.0 / cam.fps
    if opts.sync_threshold_ms > half_period_ms:
        raise ConfigError(f"camera.options.sync_threshold_ms: {opts.sync_threshold_ms} exceeds half a frame "
                          f"period ({half_period_ms:.1f} ms at {cam.fps} fps): pairs could mix frames")
    if opts.reconnect_max_s < opts.reconnect_initial_s:
        raise ConfigError("camera.options.reconnect_max_s: must be >= reconnect_initial_s")
    return OakDPlan(cam.width, cam.height, cam.fps, opts)


def add_sync(pipeline: Any, plan: OakDPlan, on_host: bool = False) -> Any:
    """A Sync node pairing inputs "rgb" and "depth" within the plan's threshold (on the device or host)."""
    from nbs_edge.drivers.oakd_calibration import require_depthai

    dai = require_depthai()
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(plan.sync_threshold)
    sync.setRunOnHost(on_host)
    return sync


def build_pipeline(pipeline: Any, plan: OakDPlan) -> Any:
    """Create the device graph on ``pipeline`` (bound to a device); returns the host queue of pairs."""
    from nbs_edge.drivers.oakd_calibration import require_depthai, socket_by_name

    dai = require_depthai()
    o = plan.options
    color = pipeline.create(dai.node.Camera).build(socket_by_name(o.color_socket))
    rgb_out = color.requestOutput((plan.width, plan.height), type=dai.ImgFrame.Type.RGB888i, fps=plan.fps,
                                  enableUndistortion=o.undistort_color)
    left = pipeline.create(dai.node.Camera).build(socket_by_name(o.left_socket))
    right = pipeline.create(dai.node.Camera).build(socket_by_name(o.right_socket))
    stereo = pipeline.create(dai.node.StereoDepth).build(
        left.requestOutput(o.stereo_size, fps=plan.fps), right.requestOutput(o.stereo_size, fps=plan.fps),
        presetMode=getattr(dai.node.StereoDepth.PresetMode, o.stereo_preset))
    stereo.setDepthAlign(socket_by_name(o.color_socket))
    stereo.setOutputSize(plan.width, plan.height)
    stereo.setLeftRightCheck(o.left_right_check)
    stereo.setSubpixel(o.subpixel)
    stereo.setExtendedDisparity(o.extended_disparity)
    sync = add_sync(pipeline, plan)
    rgb_out.link(sync.inputs["rgb"])
    stereo.depth.link(sync.inputs["depth"])
    return sync.out.createOutputQueue(maxSize=o.queue_size, blocking=False)


# --------------------------------------------------------------------------- message conversion


def timedelta_ns(td: datetime.timedelta) -> int:
    """Exact integer nanoseconds of a timedelta (no float rounding)."""
    return ((td.days * 86400 + td.seconds) * 1_000_000 + td.microseconds) * 1000


@dataclass(frozen=True)
class OakDPair:
    """One synchronised pair converted to our units."""

    color: np.ndarray  # [H, W, 3] uint8 RGB
    depth: np.ndarray  # [H, W] float32 metres, 0 = none
    t_device_ns: int  # colour frame, device clock
    skew_ns: int  # |t_color - t_depth|
    color_frame: Any  # the dai.ImgFrame (for its transformation)


def color_to_rgb(frame: Any) -> np.ndarray:
    """An ImgFrame of any colour type -> RGB uint8 (H, W, 3)."""
    from nbs_edge.drivers.oakd_calibration import require_depthai

    T = require_depthai().ImgFrame.Type
    kind = frame.getType()
    if kind == T.RGB888i:
        rgb = np.asarray(frame.getFrame())
    else:
        bgr = np.asarray(frame.getCvFrame())  # depthai converts NV12/planar/BGR to interleaved BGR
        if bgr.ndim != 3 or bgr.shape[2] != 3:
            raise DataError(f"OAK-D colour frame of type {kind} did not convert to 3 channels: {bgr.shape}")
        rgb = bgr[..., ::-1]
    return np.ascontiguousarray(rgb, dtype=np.uint8)


def depth_to_metres(frame: Any) -> np.ndarray:
    """A RAW16 depth ImgFrame (millimetres) -> float32 metres (H, W), 0 = no reading."""
    raw = np.asarray(frame.getFrame())
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(f"OAK-D depth frame: expected uint16 HxW millimetres, got {raw.dtype} {raw.shape}")
    return raw.astype(np.float32) * np.float32(0.001)


def convert_group(group: Any, plan: OakDPlan) -> OakDPair:
    """A Sync MessageGroup -> OakDPair; DataError for wrong sizes, ProtocolError for a bad group."""
    try:
        names = set(group.getMessageNames())
    except AttributeError:
        raise ProtocolError(f"OAK-D: expected a MessageGroup, got {type(group).__name__}") from None
    if not {"rgb", "depth"} <= names:
        raise ProtocolError(f"OAK-D: synchronised group lacks rgb/depth (has {sorted(names)})")
    rgb_f, depth_f = group["rgb"], group["depth"]
    color = color_to_rgb(rgb_f)
    depth = depth_to_metres(depth_f)
    want = (plan.height, plan.width)
    if color.shape[:2] != want:
        raise DataError(f"OAK-D colour is {color.shape[1]}x{color.shape[0]}, configured {plan.width}x{plan.height}")
    if depth.shape != want:
        raise DataError(f"OAK-D depth is {depth.shape[1]}x{depth.shape[0]}, configured {plan.width}x{plan.height} "
                        f"(is depth aligned to colour?)")
    t_rgb = timedelta_ns(rgb_f.getTimestampDevice())
    t_depth = timedelta_ns(depth_f.getTimestampDevice())
    return OakDPair(color, depth, t_rgb, abs(t_rgb - t_depth), rgb_f)


__all__ = ["OakDOptions", "OakDPair", "OakDPlan", "add_sync", "build_pipeline", "color_to_rgb", "convert_group",
           "depth_to_metres", "plan_pipeline", "timedelta_ns"]
