"""Topic and frame-id naming of a session recording (the one place these strings are built)."""

from __future__ import annotations

BASE_FRAME = "base"
TF = "/tf"
EVENTS = "/events"
SELECTION = "/selection"
METRICS = "/metrics"
GT_PREFIX = "/gt"
LOG = "/log"  # the events as foxglove.Log (the Log panel)
SPLAT = "/splat"  # the current Gaussians as foxglove.PointCloud
SELECTION_SCENE = "/selection/scene"  # candidate frusta, the chosen one and the scores (foxglove.SceneUpdate)
VIEWS_SCENE = "/views/scene"  # the views trained on as frusta (foxglove.SceneUpdate)
ROBOT_DESCRIPTION = "/robot_description"  # the arm's URDF text (JSON {"data": ...}, like std_msgs/String)


def _norm_prefix(prefix: str) -> str:
    if not prefix:
        return ""
    return "/" + prefix.strip("/")


def camera_color(camera_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/camera/{camera_id}/color"


def camera_depth(camera_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/camera/{camera_id}/depth"


def camera_calibration(camera_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/camera/{camera_id}/calibration"


def camera_topic(camera_id: str, name: str, prefix: str = "") -> str:
    """Any other per-camera image, e.g. ``camera_topic("camera0", "instances", "/gt")``."""
    return f"{_norm_prefix(prefix)}/camera/{camera_id}/{name}"


def camera_pose(camera_id: str, prefix: str = "") -> str:
    """The pose a frame was taken at (foxglove.PoseInFrame in the base frame)."""
    return f"{_norm_prefix(prefix)}/camera/{camera_id}/pose"


def tf(prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}{TF}"


def arm_joint_states(arm_id: str) -> str:
    return f"/arm/{arm_id}/joint_states"


def arm_status(arm_id: str) -> str:
    return f"/arm/{arm_id}/status"


def arm_tcp_pose(arm_id: str) -> str:
    """The TCP pose the arm measured (foxglove.PoseInFrame in the base frame)."""
    return f"/arm/{arm_id}/tcp_pose"


def tactile_image(sensor_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/tactile/{sensor_id}/image"


def tactile_meta(sensor_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/tactile/{sensor_id}/meta"


def tactile_pose(sensor_id: str, prefix: str = "") -> str:
    return f"{_norm_prefix(prefix)}/tactile/{sensor_id}/pose"


def frame_id(name: str, prefix: str = "") -> str:
    """Frame id of a device frame; ground-truth frames get their own names (``gt/camera0``)."""
    p = prefix.strip("/")
    return f"{p}/{name}" if p else name


def tcp_frame(arm_id: str) -> str:
    return f"{arm_id}/tcp"


def is_ground_truth(topic: str) -> bool:
    return topic == GT_PREFIX or topic.startswith(GT_PREFIX + "/")
