"""Encoding of readings to Foxglove protobuf message bytes and back (pure functions, no I/O).

Poses: ``foxglove.FrameTransform`` (an edge of the TF tree) and ``foxglove.PoseInFrame`` (the pose a
reading carries), float64 translation + quaternion: exact to ~1e-16 (resume keeps its exact poses
in the checkpoint and in ``/views``). Files of earlier versions carry the exact 4x4 matrix in a
private protobuf field 1000 after a FrameTransform; it is still read back, never written.
"""

from __future__ import annotations

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import DecodeError

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, make_pose, matrix_to_quat, quat_to_matrix

EXACT_POSE_FIELD = 1000  # read only (files of earlier versions)
_EXACT_TAG = bytes([0xC2, 0x3E, 0x80, 0x01])  # varint((1000 << 3) | 2), varint(128)
_EXACT_LEN = len(_EXACT_TAG) + 128
_MAX_DEPTH_16UC1_M = 65.535


def _stamp(msg: object, t_ns: int) -> None:
    msg.timestamp.FromNanoseconds(int(t_ns))  # type: ignore[attr-defined]


def _parse(cls: type, data: bytes, what: str):  # noqa: ANN202 - returns a protobuf message of cls
    try:
        return cls.FromString(data)
    except DecodeError as exc:
        raise DataError(f"{what}: not a valid {cls.DESCRIPTOR.full_name} message ({exc})") from None


# --------------------------------------------------------------------------- poses


def _checked_pose(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DataError(f"pose {what}: expected a finite 4x4 matrix, got shape {T.shape}")
    return T


def pose_message(T: np.ndarray, what: str = "pose") -> Pose:
    """foxglove.Pose of a 4x4 float64 rigid transform."""
    T = _checked_pose(T, what)
    q = matrix_to_quat(T[:3, :3])
    return Pose(position=Vector3(x=T[0, 3], y=T[1, 3], z=T[2, 3]), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def pose_matrix(pose: Pose) -> np.ndarray:
    """4x4 float64 of a foxglove.Pose."""
    t, r = pose.position, pose.orientation
    return make_pose(quat_to_matrix([r.x, r.y, r.z, r.w]), [t.x, t.y, t.z])


def encode_transform(parent: str, child: str, T: np.ndarray, t_ns: int) -> bytes:
    """FrameTransform parent->child (T = T_parent_child, 4x4 float64)."""
    p = pose_message(T, f"{parent}->{child}")
    msg = FrameTransform(parent_frame_id=parent, child_frame_id=child, translation=p.position, rotation=p.orientation)
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def encode_pose(frame_id: str, T: np.ndarray, t_ns: int) -> bytes:
    """PoseInFrame: the pose T (4x4 float64) of a reading, expressed in ``frame_id``."""
    msg = PoseInFrame(frame_id=frame_id, pose=pose_message(T, f"in {frame_id}"))
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_pose(data: bytes, what: str = "PoseInFrame") -> tuple[str, np.ndarray]:
    """(frame_id, T) of a PoseInFrame."""
    msg = _parse(PoseInFrame, data, what)
    return msg.frame_id, pose_matrix(msg.pose)


def decode_transform(data: bytes, what: str = "FrameTransform") -> tuple[str, str, np.ndarray]:
    """(parent, child, T_parent_child); bit-exact when an earlier version's exact-matrix field is present."""
    msg = _parse(FrameTransform, data, what)
    T_std = pose_matrix(Pose(position=msg.translation, orientation=msg.rotation))
    if len(data) >= _EXACT_LEN and data[-_EXACT_LEN:-128] == _EXACT_TAG:
        T = np.frombuffer(data[-128:], dtype="<f8").reshape(4, 4).astype(np.float64)
        if np.allclose(T, T_std, atol=1e-6):
            return msg.parent_frame_id, msg.child_frame_id, T
    return msg.parent_frame_id, msg.child_frame_id, T_std


# --------------------------------------------------------------------------- images


def encode_color(rgb: np.ndarray, fmt: str, jpeg_quality: int, frame_id: str, t_ns: int) -> bytes:
    """CompressedImage (png or jpeg) of an RGB uint8 (H, W, 3) or mono (H, W) image."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    if fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    elif fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise DataError(f"colour format must be 'png' or 'jpeg', got {fmt!r}")
    if not ok:
        raise DataError(f"{frame_id}: {fmt} encoding failed for image {rgb.shape} {rgb.dtype}")
    msg = CompressedImage(frame_id=frame_id, format=fmt, data=buf.tobytes())
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_compressed(data: bytes, what: str = "CompressedImage") -> tuple[np.ndarray, str]:
    """(RGB uint8 (H, W, 3) or mono (H, W), frame_id)."""
    msg = _parse(CompressedImage, data, what)
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{what}: {msg.format or 'image'} data could not be decoded")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img), msg.frame_id


_RAW_ENCODINGS = {"mono8": (np.uint8, 1), "rgb8": (np.uint8, 3), "mono16": ("<u2", 1), "16UC1": ("<u2", 1),
                  "32FC1": ("<f4", 1)}


def encode_raw(array: np.ndarray, frame_id: str, t_ns: int, encoding: str | None = None) -> bytes:
    """RawImage: uint8 (H, W) mono8 (bool as 0/1), uint8 (H, W, 3) rgb8, uint16 mono16, float32 32FC1."""
    a = np.asarray(array)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    if encoding is None:
        if a.dtype == np.uint8 and a.ndim == 2:
            encoding = "mono8"
        elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
            encoding = "rgb8"
        elif a.dtype == np.uint16 and a.ndim == 2:
            encoding = "mono16"
        elif a.dtype == np.float32 and a.ndim == 2:
            encoding = "32FC1"
        else:
            raise DataError(f"{frame_id}: image dtype {a.dtype} shape {a.shape} has no RawImage encoding "
                            "(use uint8 HxW/HxWx3, uint16 HxW, float32 HxW)")
    dtype, channels = _RAW_ENCODINGS[encoding]
    h, w = a.shape[:2]
    buf = np.ascontiguousarray(a, dtype=dtype).tobytes()
    itemsize = np.dtype(dtype).itemsize
    msg = RawImage(frame_id=frame_id, width=w, height=h, encoding=encoding, step=w * channels * itemsize, data=buf)
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_raw(data: bytes, what: str = "RawImage") -> tuple[np.ndarray, str, str]:
    """(array, encoding, frame_id): uint8 / uint16 / float32 as written."""
    msg = _parse(RawImage, data, what)
    if msg.encoding not in _RAW_ENCODINGS:
        raise DataError(f"{what}: unsupported RawImage encoding {msg.encoding!r}")
    dtype, channels = _RAW_ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    row = msg.width * channels * itemsize
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise DataError(f"{what}: {msg.width}x{msg.height} {msg.encoding} needs {msg.step * msg.height} bytes "
                        f"(step {msg.step}), got {len(msg.data)}")
    rows = np.frombuffer(msg.data, np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    arr = np.ascontiguousarray(rows).view(dtype).reshape((msg.height, msg.width, channels))
    arr = arr[..., 0] if channels == 1 else arr
    return arr.astype(np.dtype(dtype).newbyteorder("="), copy=False), msg.encoding, msg.frame_id


POINT_FIELDS = ("x", "y", "z")
NORMAL_FIELDS = ("nx", "ny", "nz")


def encode_point_cloud(points: np.ndarray, frame_id: str, t_ns: int, normals: np.ndarray | None = None) -> bytes:
    """PointCloud of float32 x, y, z [N, 3] (and nx, ny, nz [N, 3]) per point, in ``frame_id`` (identity pose)."""
    cols = [np.asarray(points, dtype=np.float64)]
    if normals is not None:
        cols.append(np.asarray(normals, dtype=np.float64))
    for c in cols:
        if c.ndim != 2 or c.shape[1] != 3 or len(c) != len(cols[0]) or not np.all(np.isfinite(c)):
            raise DataError(f"{frame_id}: point cloud points/normals must be finite [N, 3] of one N, got "
                            f"{[x.shape for x in cols]}")
    names = POINT_FIELDS + (NORMAL_FIELDS if normals is not None else ())
    data = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype="<f4")
    fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32) for i, n in enumerate(names)]
    msg = PointCloud(frame_id=frame_id, point_stride=4 * len(names), fields=fields, data=data.tobytes())
    msg.pose.orientation.w = 1.0
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_point_cloud(data: bytes, what: str = "PointCloud") -> tuple[dict[str, np.ndarray], str]:
    """({field name: [N] float32}, frame_id) of a PointCloud whose fields are all FLOAT32."""
    msg = _parse(PointCloud, data, what)
    stride = msg.point_stride
    if stride <= 0 or len(msg.data) % stride:
        raise DataError(f"{what}: {len(msg.data)} bytes are not a whole number of {stride}-byte points")
    raw = np.frombuffer(msg.data, np.uint8).reshape(-1, stride)
    out = {}
    for f in msg.fields:
        if f.type != PackedElementField.FLOAT32 or f.offset + 4 > stride:
            raise DataError(f"{what}: field {f.name!r} is not a FLOAT32 inside the {stride}-byte point")
        out[f.name] = np.ascontiguousarray(raw[:, f.offset:f.offset + 4]).view("<f4").reshape(-1).astype(np.float32)
    return out, msg.frame_id


def encode_depth(depth_m: np.ndarray, encoding: str, frame_id: str, t_ns: int) -> bytes:
    """Depth float32 metres (H, W) as RawImage 16UC1 millimetres or 32FC1 metres (0 = no reading)."""
    if encoding == "16UC1":
        if depth_m.size and float(depth_m.max()) > _MAX_DEPTH_16UC1_M:
            raise DataError(f"{frame_id}: depth {float(depth_m.max()):.3f} m exceeds the 16UC1 range "
                            f"({_MAX_DEPTH_16UC1_M} m); record with depth_encoding = '32FC1'")
        mm = np.rint(depth_m.astype(np.float64) * 1000.0).astype(np.uint16)
        return encode_raw(mm, frame_id, t_ns, "16UC1")
    if encoding == "32FC1":
        return encode_raw(depth_m.astype(np.float32, copy=False), frame_id, t_ns, "32FC1")
    raise DataError(f"depth encoding must be '16UC1' or '32FC1', got {encoding!r}")


def decode_depth(data: bytes, what: str = "depth") -> np.ndarray:
    """Depth float32 metres (H, W) from 16UC1 (mm) or 32FC1 (m)."""
    arr, encoding, _ = decode_raw(data, what)
    if encoding == "16UC1" or encoding == "mono16":
        return (arr.astype(np.float64) / 1000.0).astype(np.float32)  # = float32(mm / 1000) exactly
    if encoding == "32FC1":
        return arr.astype(np.float32, copy=True)
    raise DataError(f"{what}: depth must be 16UC1 or 32FC1, got {encoding}")


# --------------------------------------------------------------------------- calibration, joints


def encode_calibration(cam: PinholeCamera, frame_id: str, t_ns: int) -> bytes:
    model = "rational_polynomial" if len(cam.dist) == 8 else "plumb_bob"
    K = cam.K
    P = np.hstack([K, np.zeros((3, 1))])
    msg = CameraCalibration(frame_id=frame_id, width=cam.width, height=cam.height, distortion_model=model,
                            D=list(cam.dist), K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
                            P=P.ravel().tolist())
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_calibration(data: bytes, what: str = "CameraCalibration") -> PinholeCamera:
    msg = _parse(CameraCalibration, data, what)
    if len(msg.K) != 9:
        raise DataError(f"{what}: K needs 9 values, got {len(msg.K)}")
    K = np.asarray(msg.K, dtype=np.float64).reshape(3, 3)
    return PinholeCamera.from_K(K, int(msg.width), int(msg.height), list(msg.D))


def joint_names(n: int) -> list[str]:
    return [f"joint_{i + 1}" for i in range(n)]


def encode_joint_states(q: np.ndarray, t_ns: int) -> bytes:
    msg = JointStates(joints=[JointState(name=name, position=float(v))
                              for name, v in zip(joint_names(len(q)), q, strict=True)])
    _stamp(msg, t_ns)
    return msg.SerializeToString()


def decode_joint_states(data: bytes, what: str = "JointStates") -> np.ndarray:
    msg = _parse(JointStates, data, what)
    return np.array([j.position for j in msg.joints], dtype=np.float64)


# --------------------------------------------------------------------------- logs

_LOG_LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR, "fatal": Log.FATAL}


def encode_log(message: str, level: str, name: str, t_ns: int) -> bytes:
    """foxglove.Log of one line (level debug / info / warning / error / fatal; anything else: unknown)."""
    msg = Log(level=_LOG_LEVELS.get(level.lower(), Log.UNKNOWN), message=message, name=name)
    _stamp(msg, t_ns)
    return msg.SerializeToString()
