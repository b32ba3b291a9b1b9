"""Kortex framing: TCP records, header bit fields, function UIDs, typed protocol errors, resync.

TCP record = magic ``07 78 45 74 52 6F 4B 07`` + big-endian uint32 length + serialized ``Frame``;
UDP = one ``Frame`` per datagram. Header words are protobuf fixed32 (little-endian inside the Frame)
with the bit fields of KORTEX.md. Unlike the vendor reader, :class:`TcpDeframer` caps the length and
resynchronises on the next magic after garbage, so a bad peer can neither hang us nor grow a buffer.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from nbs_edge.drivers.kinova.proto import pb
from nbs_edge.errors import ProtocolError

MAGIC = b"\x07xEtRoK\x07"
PREFIX_LEN = 12
HEADER_VERSION = 1
SERVICE_VERSION = 1
DEFAULT_MAX_FRAME = 1 << 20  # our cap on a TCP record's Frame length (the vendor has none)
MAX_UDP_FRAME = 65507
MAX_PAYLOAD_LEN = (1 << 24) - 1


class FrameType(IntEnum):
    RESERVED = 0
    REQUEST = 1
    RAW = 2
    RESPONSE = 3
    NOTIFICATION = 5
    PING = 7
    PONG = 8


class ErrorCode(IntEnum):
    NONE = 0
    PROTOCOL_SERVER = 1
    PROTOCOL_CLIENT = 2
    DEVICE = 3
    INTERNAL = 4


class SubError(IntEnum):
    """The SubErrorCodes nbs-edge names (others are carried as plain ints)."""

    NONE = 0
    METHOD_FAILED = 1
    INVALID_PARAM = 3
    UNSUPPORTED_SERVICE = 4
    UNSUPPORTED_METHOD = 5
    FRAME_DECODING_ERR = 8
    INCOMPATIBLE_HEADER_VERSION = 9
    UNSUPPORTED_FRAME_TYPE = 10
    INVALID_SESSION = 12
    PAYLOAD_DECODING_ERR = 13
    UNREGISTERED_FRAME_RECEIVED = 14
    INVALID_PASSWORD = 15
    ROBOT_MOVEMENT_IN_PROGRESS = 18
    ROBOT_IN_FAULT = 22
    ROBOT_IN_EMERGENCY_STOP = 25
    INVALID_USER_SESSION_ACCESS = 54
    CONTROL_OUTSIDE_WORKSPACE = 56
    CONTROL_JOINT_POSITION_LIMIT = 65


def sub_error_name(code: int) -> str:
    try:
        return SubError(code).name
    except ValueError:
        return f"SUB_ERROR_{code}"


class ServiceId(IntEnum):
    SESSION = 1
    BASE = 2
    BASE_CYCLIC = 3
    ACTUATOR_CYCLIC = 11
    CONTROL_CONFIG = 16
    DEVICE_MANAGER = 23


@dataclass(frozen=True)
class Function:
    """One RPC: 28-bit UID (serviceId << 16 | functionId), name and input/output message classes."""

    uid: int
    name: str
    request: type
    response: type

    @property
    def service_id(self) -> int:
        return self.uid >> 16


_E = pb.Empty
FUNCTIONS: dict[int, Function] = {
    f.uid: f
    for f in [
        Function(0x10001, "CreateSession", pb.CreateSessionInfo, _E),
        Function(0x10002, "CloseSession", _E, _E),
        Function(0x10003, "KeepAlive", _E, _E),
        Function(0x2002B, "ReadAction", pb.ActionHandle, pb.Action),
        Function(0x2002C, "ReadAllActions", pb.RequestedActionType, pb.ActionList),
        Function(0x2002F, "ExecuteActionFromReference", pb.ActionHandle, _E),
        Function(0x20030, "ExecuteAction", pb.Action, _E),
        Function(0x20031, "PauseAction", _E, _E),
        Function(0x20032, "StopAction", _E, _E),
        Function(0x20033, "ResumeAction", _E, _E),
        Function(0x20061, "Unsubscribe", pb.NotificationHandle, _E),
        Function(0x2006A, "OnNotificationActionTopic", pb.NotificationOptions, pb.NotificationHandle),
        Function(0x200B0, "OnNotificationArmStateTopic", pb.NotificationOptions, pb.NotificationHandle),
        Function(0x2006D, "PlayCartesianTrajectory", pb.ConstrainedPose, _E),
        Function(0x2007C, "PlayJointTrajectory", pb.ConstrainedJointAngles, _E),
        Function(0x20070, "Stop", _E, _E),
        Function(0x20091, "ApplyEmergencyStop", _E, _E),
        Function(0x20092, "ClearFaults", _E, _E),
        Function(0x20098, "SetServoingMode", pb.ServoingModeInformation, _E),
        Function(0x20073, "GetMeasuredCartesianPose", _E, pb.Pose),
        Function(0x2007E, "GetMeasuredJointAngles", _E, pb.JointAngles),
        Function(0x200AF, "GetArmState", _E, pb.ArmStateInformation),
        Function(0x200E9, "ComputeForwardKinematics", pb.JointAngles, pb.Pose),
        Function(0x200EA, "ComputeInverseKinematics", pb.IKData, pb.JointAngles),
        Function(0x30003, "RefreshFeedback", _E, pb.Feedback),
    ]
}
UID = type("UID", (), {f.name: f.uid for f in FUNCTIONS.values()})  # UID.CreateSession == 0x10001
KNOWN_SERVICES = frozenset(f.service_id for f in FUNCTIONS.values())
# notification topics: subscribe UID -> the topic message delivered with that handle
TOPICS: dict[int, type] = {0x2006A: pb.ActionNotification, 0x200B0: pb.ArmStateNotification}


class KortexProtocolError(ProtocolError):
    """Malformed Kortex bytes. ``sub_error`` is the SubErrorCodes value a server would reply with;
    ``header`` is the decoded header when the fault lies past it (so a reply can be addressed)."""

    def __init__(self, message: str, sub_error: int = SubError.FRAME_DECODING_ERR,
                 header: FrameHeader | None = None) -> None:
        super().__init__(message)
        self.sub_error = int(sub_error)
        self.header = header


class KortexFrameTooLong(KortexProtocolError):
    """A TCP record whose length field exceeds the reader's cap (the record is skipped)."""


def _check_field(name: str, value: int, bits: int) -> int:
    value = int(value)
    if not 0 <= value < (1 << bits):
        raise ValueError(f"Kortex header: {name}={value} does not fit in {bits} bits")
    return value


@dataclass(frozen=True)
class FrameHeader:
    """The four header words as named bit fields."""

    frame_type: int
    message_id: int = 0
    session_id: int = 0
    service_id: int = 0
    function_id: int = 0
    device_id: int = 0
    error_code: int = 0
    sub_error_code: int = 0
    payload_length: int = 0
    header_version: int = HEADER_VERSION
    service_version: int = SERVICE_VERSION

    @property
    def uid(self) -> int:
        return (self.service_id << 16) | self.function_id

    @classmethod
    def for_uid(cls, frame_type: int, uid: int, **kw: int) -> FrameHeader:
        return cls(frame_type=frame_type, service_id=(uid >> 16) & 0xFFF, function_id=uid & 0xFFFF, **kw)

    def words(self) -> tuple[int, int, int, int]:
        """(frame_info, message_info, service_info, payload_info); ValueError if a field overflows."""
        frame_info = (_check_field("headerVersion", self.header_version, 4) << 28
                      | _check_field("frameType", self.frame_type, 4) << 24
                      | _check_field("deviceId", self.device_id, 8) << 16
                      | _check_field("errorCode", self.error_code, 4) << 12
                      | _check_field("subErrorCode", self.sub_error_code, 12))
        message_info = _check_field("sessionId", self.session_id, 16) << 16 | _check_field(
            "messageId", self.message_id, 16)
        service_info = (_check_field("serviceVersion", self.service_version, 4) << 28
                        | _check_field("serviceId", self.service_id, 12) << 16
                        | _check_field("functionId", self.function_id, 16))
        payload_info = _check_field("payloadLength", self.payload_length, 24)
        return frame_info, message_info, service_info, payload_info

    @classmethod
    def from_words(cls, frame_info: int, message_info: int, service_info: int, payload_info: int) -> FrameHeader:
        return cls(
            header_version=frame_info >> 28 & 0xF, frame_type=frame_info >> 24 & 0xF,
            device_id=frame_info >> 16 & 0xFF, error_code=frame_info >> 12 & 0xF, sub_error_code=frame_info & 0xFFF,
            session_id=message_info >> 16 & 0xFFFF, message_id=message_info & 0xFFFF,
            service_version=service_info >> 28 & 0xF, service_id=service_info >> 16 & 0xFFF,
            function_id=service_info & 0xFFFF, payload_length=payload_info & 0xFFFFFF,
        )


@dataclass(frozen=True)
class KortexFrame:
    header: FrameHeader
    payload: bytes = b""

    def parse(self, message_type: type):
        """The payload parsed as ``message_type``; KortexProtocolError (PAYLOAD_DECODING_ERR) if it is not one."""
        return parse_message(message_type, self.payload, self.header)


def parse_message(message_type: type, data: bytes, header: FrameHeader | None = None):
    msg = message_type()
    try:
        msg.ParseFromString(data)
    except Exception as exc:  # noqa: BLE001 - every protobuf failure becomes one typed error
        raise KortexProtocolError(f"Kortex payload is not a valid {message_type.__name__}: {exc}",
                                  SubError.PAYLOAD_DECODING_ERR, header) from None
    return msg


def encode_frame(frame: KortexFrame) -> bytes:
    """Serialized Frame (the UDP datagram / TCP record body); payload_length is set from the payload."""
    if len(frame.payload) > MAX_PAYLOAD_LEN:
        raise ValueError(f"Kortex payload of {len(frame.payload)} B exceeds the 24-bit payloadLength")
    h = frame.header
    if h.payload_length != len(frame.payload):
        h = FrameHeader(**{**h.__dict__, "payload_length": len(frame.payload)})
    fi, mi, si, pi = h.words()
    msg = pb.Frame(header=pb.Header(frame_info=fi, message_info=mi, service_info=si, payload_info=pi),
                   payload=frame.payload)
    return msg.SerializeToString()


def tcp_record(frame_bytes: bytes) -> bytes:
    return MAGIC + struct.pack(">I", len(frame_bytes)) + frame_bytes


def encode_tcp(frame: KortexFrame) -> bytes:
    return tcp_record(encode_frame(frame))


def decode_frame(data: bytes, *, check_uid: bool = True) -> KortexFrame:
    """Parse and validate one serialized Frame.

    Raises KortexProtocolError: garbage protobuf (FRAME_DECODING_ERR), headerVersion != 1
    (INCOMPATIBLE_HEADER_VERSION), payloadLength not matching the payload (FRAME_DECODING_ERR),
    unknown service (UNSUPPORTED_SERVICE) or function (UNSUPPORTED_METHOD) when ``check_uid``.
    """
    msg = pb.Frame()
    try:
        msg.ParseFromString(bytes(data))
    except Exception as exc:  # noqa: BLE001
        raise KortexProtocolError(f"Kortex frame does not decode ({len(data)} B): {exc}",
                                  SubError.FRAME_DECODING_ERR) from None
    if not msg.HasField("header"):
        raise KortexProtocolError(f"Kortex frame has no header ({len(data)} B)", SubError.FRAME_DECODING_ERR)
    hd = msg.header
    header = FrameHeader.from_words(hd.frame_info, hd.message_info, hd.service_info, hd.payload_info)
    if header.header_version != HEADER_VERSION:
        raise KortexProtocolError(f"Kortex headerVersion {header.header_version} (expected {HEADER_VERSION})",
                                  SubError.INCOMPATIBLE_HEADER_VERSION, header)
    if header.payload_length != len(msg.payload):
        raise KortexProtocolError(
            f"Kortex payloadLength {header.payload_length} but {len(msg.payload)} B of payload "
            f"(message {header.message_id})", SubError.FRAME_DECODING_ERR, header)
    if check_uid and header.frame_type in (FrameType.REQUEST, FrameType.RESPONSE) and header.uid not in FUNCTIONS:
        if header.service_id not in KNOWN_SERVICES:
            raise KortexProtocolError(f"Kortex service {header.service_id} unknown (UID {header.uid:#x})",
                                      SubError.UNSUPPORTED_SERVICE, header)
        raise KortexProtocolError(f"Kortex function UID {header.uid:#x} unknown", SubError.UNSUPPORTED_METHOD, header)
    return KortexFrame(header, bytes(msg.payload))


class TcpDeframer:
    """Incremental TCP record reader with a length cap and resynchronisation on the magic.

    ``feed(data)`` returns complete Frame bodies (bytes) interleaved with KortexProtocolErrors for
    skipped garbage or over-long records; it never raises. The buffer never holds more than
    ``max_frame + PREFIX_LEN`` bytes. ``eof()`` raises when a record was cut short.
    """

    def __init__(self, max_frame: int = DEFAULT_MAX_FRAME) -> None:
        if max_frame <= 0:
            raise ValueError("max_frame must be positive")
        self.max_frame = max_frame
        self._buf = bytearray()
        self._skip = 0  # bytes of an over-long record still to discard

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes | KortexProtocolError]:
        out: list[bytes | KortexProtocolError] = []
        if self._skip:
            n = min(self._skip, len(data))
            self._skip -= n
            data = data[n:]
        self._buf += data
        while self._buf:
            if not self._buf.startswith(MAGIC[: min(len(self._buf), len(MAGIC))]):
                out.append(self._resync())
                continue
            if len(self._buf) < PREFIX_LEN:
                break
            (length,) = struct.unpack_from(">I", self._buf, len(MAGIC))
            if length > self.max_frame:
                out.append(KortexFrameTooLong(
                    f"Kortex record of {length} B exceeds the {self.max_frame} B cap; record skipped"))
                del self._buf[:PREFIX_LEN]
                drop = min(length, len(self._buf))
                del self._buf[:drop]
                self._skip = length - drop
                if self._skip:
                    break
                continue
            if len(self._buf) < PREFIX_LEN + length:
                break
            out.append(bytes(self._buf[PREFIX_LEN: PREFIX_LEN + length]))
            del self._buf[: PREFIX_LEN + length]
        return out

    def _resync(self) -> KortexProtocolError:
        """Drop bytes up to the next possible magic (or a partial magic at the end)."""
        idx = self._buf.find(MAGIC, 1)
        if idx < 0:  # keep a tail that could be the start of a magic
            idx = len(self._buf)
            for k in range(min(len(MAGIC) - 1, len(self._buf) - 1), 0, -1):
                if self._buf.endswith(MAGIC[:k]):
                    idx = len(self._buf) - k
                    break
        dropped = bytes(self._buf[: min(idx, 16)])
        del self._buf[:idx]
        return KortexProtocolError(f"bad Kortex magic: skipped {idx} B starting {dropped.hex(' ')}")

    def eof(self) -> None:
        """Call at end of stream: KortexProtocolError if a record is incomplete."""
        if self._buf or self._skip:
            n, self._buf, self._skip = len(self._buf), bytearray(), 0
            raise KortexProtocolError(f"Kortex stream ended inside a record ({n} B buffered): truncated payload")
