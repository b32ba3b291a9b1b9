"""What the 3D panel draws besides the readings: the splat as a ``foxglove.PointCloud`` and camera views
as frusta in a ``foxglove.SceneUpdate`` (pure encoders: numpy in, protobuf bytes out).

Points and frusta are given in the base frame (metres, z up); camera poses are ``T_base_camera``
(OpenCV camera frame: x right, y down, z forward).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from nbs_edge.errors import DataError

_F32, _U8 = PackedElementField.FLOAT32, PackedElementField.UINT8
CLOUD_FIELDS = (("x", 0, _F32), ("y", 4, _F32), ("z", 8, _F32), ("red", 12, _U8), ("green", 13, _U8),
                ("blue", 14, _U8), ("alpha", 15, _U8))
CLOUD_STRIDE = 16
_IDENTITY = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))


def _stamp(msg: object, t_ns: int) -> None:
    msg.timestamp.FromNanoseconds(int(t_ns))  # type: ignore[attr-defined]


def encode_point_cloud(points: np.ndarray, rgba: np.ndarray, frame_id: str, t_ns: int) -> bytes:
    """PointCloud of points [N, 3] (float32 x y z) with colours rgba [N, 4] (uint8 red green blue alpha)."""
    points = np.asarray(points)
    rgba = np.asarray(rgba)
    n = points.shape[0]
    if points.shape != (n, 3) or rgba.shape != (n, 4) or rgba.dtype != np.uint8:
        raise DataError(f"point cloud: points must be [N, 3] and rgba [N, 4] uint8, got {points.shape} and "
                        f"{rgba.shape} {rgba.dtype}")
    if not np.all(np.isfinite(points)):
        raise DataError("point cloud: non-finite point coordinates")
    rows = np.empty(n, dtype=np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)]))
    rows["xyz"], rows["rgba"] = points, rgba
    msg = PointCloud(frame_id=frame_id, pose=_IDENTITY, point_stride=CLOUD_STRIDE, data=rows.tobytes(),
                     fields=[PackedElementField(name=name, offset=off, type=kind) for name, off, kind in CLOUD_FIELDS])
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_point_cloud(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(points [N, 3] float32, rgba [N, 4] uint8) of a cloud written by :func:`encode_point_cloud`."""
    msg = PointCloud.FromString(data)
    if msg.point_stride != CLOUD_STRIDE or [(f.name, f.offset, f.type) for f in msg.fields] != list(CLOUD_FIELDS):
        raise DataError("point cloud: not in the x y z float32 + rgba uint8 layout")
    rows = np.frombuffer(msg.data, dtype=np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)]))
    return rows["xyz"].copy(), rows["rgba"].copy()


@dataclass(frozen=True)
class Frustum:
    """One camera drawn as a frustum: its pose, its pinhole (fx, fy, cx, cy, width, height), a colour
    (r, g, b, a in 0..1), an optional label drawn at its apex, and the line width (pixels)."""

    id: str
    T_base_camera: np.ndarray  # [4, 4]
    pinhole: tuple[float, float, float, float, int, int]
    color: tuple[float, float, float, float]
    label: str = ""
    thickness: float = 2.0


def frustum_corners(T_base_camera: np.ndarray, pinhole: Sequence[float], depth: float) -> np.ndarray:
    """[5, 3] base-frame points: the camera centre, then the image corners at ``depth`` metres
    (top-left, top-right, bottom-right, bottom-left)."""
    fx, fy, cx, cy, w, h = pinhole
    uv = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    cam = np.column_stack([(uv[:, 0] - cx) / fx * depth, (uv[:, 1] - cy) / fy * depth, np.full(4, depth)])
    pts = np.vstack([np.zeros(3), cam])
    T = np.asarray(T_base_camera, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


_FRUSTUM_EDGES = [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1)]


def encode_frusta(frusta: Sequence[Frustum], frame_id: str, t_ns: int, depth: float = 0.05,
                  replace: bool = True) -> bytes:
    """SceneUpdate with one entity per frustum (lines from the centre to the image corners at ``depth``
    and the image rectangle, plus its label); ``replace`` first deletes the topic's earlier entities."""
    entities = []
    for f in frusta:
        c = frustum_corners(f.T_base_camera, f.pinhole, depth)
        pts = [Point3(x=float(c[i, 0]), y=float(c[i, 1]), z=float(c[i, 2])) for e in _FRUSTUM_EDGES for i in e]
        color = Color(r=f.color[0], g=f.color[1], b=f.color[2], a=f.color[3])
        ent = SceneEntity(frame_id=frame_id, id=f.id, frame_locked=False,
                          lines=[LinePrimitive(type=LinePrimitive.LINE_LIST, pose=_IDENTITY, thickness=f.thickness,
                                               scale_invariant=True, points=pts, color=color)])
        if f.label:
            top = c[0] - 0.3 * depth * np.asarray(f.T_base_camera)[:3, 1]  # a little above the centre (-y)
            ent.texts.append(TextPrimitive(pose=Pose(position=Vector3(x=top[0], y=top[1], z=top[2]),
                                                     orientation=_IDENTITY.orientation),
                                           billboard=True, font_size=12.0, scale_invariant=True, color=color,
                                           text=f.label))
        _stamp(ent, t_ns)
        entities.append(ent)
    msg = SceneUpdate(entities=entities)
    if replace:
        deletion = SceneEntityDeletion(type=SceneEntityDeletion.ALL)
        _stamp(deletion, t_ns)
        msg.deletions.append(deletion)
    return msg.SerializeToString()


def score_color(score: float, lo: float, hi: float) -> tuple[float, float, float, float]:
    """Low scores blue, high scores yellow (what a candidate is worth, at a glance)."""
    x = 0.5 if not np.isfinite(score) or hi <= lo else float(np.clip((score - lo) / (hi - lo), 0.0, 1.0))
    return (0.2 + 0.8 * x, 0.3 + 0.6 * x, 0.9 - 0.8 * x, 0.9)


__all__ = ["CLOUD_FIELDS", "Frustum", "decode_point_cloud", "encode_frusta", "encode_point_cloud", "frustum_corners",
           "score_color"]
