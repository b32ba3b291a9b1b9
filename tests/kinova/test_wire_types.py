"""Every field of our Kortex subset has the number *and* the wire type of Kinova's API (KORTEX.md, "Wire types").

Protobuf drops a field sent with the wrong wire type as unknown, so a varint where the controller
sends fixed32 silently reads as zero. The table below is written from KORTEX.md, not from the
.proto; it is checked twice: against the generated descriptors, and against the tags of real
encoded bytes read by a small wire parser of our own.
"""

from __future__ import annotations

import pytest
from google.protobuf.descriptor import FieldDescriptor

from nbs_edge.drivers.kinova.proto import pb

VARINT, I64, LEN, I32 = 0, 1, 2, 5

# message -> {field: (number, wire type)}; every declared field must be listed (and nothing else)
WIRE: dict[str, dict[str, tuple[int, int]]] = {
    "Header": {"frame_info": (1, I32), "message_info": (2, I32), "service_info": (3, I32), "payload_info": (4, I32)},
    "Frame": {"header": (1, LEN), "payload": (2, LEN)},
    "Error": {"error_code": (1, VARINT), "error_sub_code": (2, VARINT), "error_sub_string": (3, LEN)},
    "Empty": {},
    "NotificationOptions": {"type": (1, VARINT), "rate_m_sec": (2, VARINT), "threshold_value": (3, I32)},
    "NotificationHandle": {"identifier": (1, VARINT)},
    "Timestamp": {"sec": (1, VARINT), "usec": (2, VARINT)},
    "CreateSessionInfo": {"username": (1, LEN), "session_inactivity_timeout": (2, VARINT), "password": (3, LEN),
                          "connection_inactivity_timeout": (4, VARINT)},
    "Pose": {"x": (1, I32), "y": (2, I32), "z": (3, I32), "theta_x": (4, I32), "theta_y": (5, I32),
             "theta_z": (6, I32)},
    "CartesianSpeed": {"translation": (1, I32), "orientation": (2, I32)},
    "CartesianTrajectoryConstraint": {"speed": (1, LEN), "duration": (2, I32)},
    "ConstrainedPose": {"target_pose": (1, LEN), "constraint": (2, LEN)},
    "JointAngle": {"joint_identifier": (1, VARINT), "value": (2, I32)},
    "JointAngles": {"joint_angles": (1, LEN)},
    "JointTrajectoryConstraint": {"type": (1, VARINT), "value": (2, I32)},
    "ConstrainedJointAngles": {"joint_angles": (1, LEN), "constraint": (2, LEN)},
    "IKData": {"cartesian_pose": (1, LEN), "guess": (2, LEN)},
    "ActionHandle": {"identifier": (1, VARINT), "action_type": (2, VARINT), "permission": (3, I32)},
    "RequestedActionType": {"action_type": (1, VARINT)},
    "Action": {"handle": (1, LEN), "name": (2, LEN), "application_data": (3, LEN), "reach_pose": (9, LEN),
               "reach_joint_angles": (10, LEN)},
    "ActionList": {"action_list": (1, LEN)},
    "ActionNotification": {"action_event": (1, VARINT), "handle": (2, LEN), "timestamp": (3, LEN),
                           "abort_details": (5, VARINT)},
    "ServoingModeInformation": {"servoing_mode": (1, VARINT)},
    "ArmStateInformation": {"active_state": (1, VARINT)},
    "ArmStateNotification": {"active_state": (1, VARINT), "timestamp": (2, LEN)},
    "BaseFeedback": {"active_state": (2, VARINT), "tool_pose_x": (13, I32), "tool_pose_y": (14, I32),
                     "tool_pose_z": (15, I32), "tool_pose_theta_x": (16, I32), "tool_pose_theta_y": (17, I32),
                     "tool_pose_theta_z": (18, I32)},
    "ActuatorFeedback": {"command_id": (1, I32), "status_flags": (2, I32), "jitter_comm": (3, I32),
                         "position": (4, I32), "velocity": (5, I32), "torque": (6, I32), "current_motor": (7, I32)},
    "Feedback": {"frame_id": (1, I32), "base": (2, LEN), "actuators": (3, LEN)},
}

_DESCRIPTOR_WIRE = {
    FieldDescriptor.TYPE_FIXED32: I32, FieldDescriptor.TYPE_FLOAT: I32, FieldDescriptor.TYPE_SFIXED32: I32,
    FieldDescriptor.TYPE_FIXED64: I64, FieldDescriptor.TYPE_DOUBLE: I64, FieldDescriptor.TYPE_SFIXED64: I64,
    FieldDescriptor.TYPE_STRING: LEN, FieldDescriptor.TYPE_BYTES: LEN, FieldDescriptor.TYPE_MESSAGE: LEN,
    FieldDescriptor.TYPE_UINT32: VARINT, FieldDescriptor.TYPE_UINT64: VARINT, FieldDescriptor.TYPE_INT32: VARINT,
    FieldDescriptor.TYPE_INT64: VARINT, FieldDescriptor.TYPE_ENUM: VARINT, FieldDescriptor.TYPE_BOOL: VARINT,
}


def test_every_message_of_the_subset_is_pinned():
    assert set(pb.DESCRIPTOR.message_types_by_name) == set(WIRE)


@pytest.mark.parametrize("name", sorted(WIRE))
def test_descriptor_numbers_and_wire_types(name):
    desc = pb.DESCRIPTOR.message_types_by_name[name]
    got = {f.name: (f.number, _DESCRIPTOR_WIRE[f.type]) for f in desc.fields}
    assert got == WIRE[name]


def _tags(data: bytes) -> list[tuple[int, int]]:
    """(field number, wire type) of each top-level field in encoded protobuf bytes (independent parser)."""
    out, i = [], 0

    def varint() -> int:
        nonlocal i
        shift = value = 0
        while True:
            b = data[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while i < len(data):
        key = varint()
        number, wire = key >> 3, key & 7
        out.append((number, wire))
        if wire == VARINT:
            varint()
        elif wire == I32:
            i += 4
        elif wire == I64:
            i += 8
        elif wire == LEN:
            n = varint()
            i += n
        else:
            raise AssertionError(f"unexpected wire type {wire}")
    assert i == len(data)
    return out


def _filled(cls, field_name: str):
    """A message with only ``field_name`` set to a non-default value."""
    msg = cls()
    f = cls.DESCRIPTOR.fields_by_name[field_name]
    if f.type == FieldDescriptor.TYPE_MESSAGE:
        sub = getattr(msg, field_name).add() if f.is_repeated \
            else getattr(msg, field_name)
        sub.SetInParent()
    elif f.type in (FieldDescriptor.TYPE_STRING, FieldDescriptor.TYPE_BYTES):
        setattr(msg, field_name, "x" if f.type == FieldDescriptor.TYPE_STRING else b"x")
    elif f.type == FieldDescriptor.TYPE_FLOAT:
        setattr(msg, field_name, 1.5)
    elif f.type == FieldDescriptor.TYPE_ENUM:
        setattr(msg, field_name, f.enum_type.values[-1].number)
    else:
        setattr(msg, field_name, 7)
    return msg


@pytest.mark.parametrize("name", sorted(n for n, fields in WIRE.items() if fields))
def test_encoded_tags_carry_the_pinned_wire_types(name):
    cls = getattr(pb, name)
    for field_name, expected in WIRE[name].items():
        assert _tags(_filled(cls, field_name).SerializeToString()) == [expected], f"{name}.{field_name}"


def test_a_controller_fixed32_value_reads_back():
    """What a real controller sends (fixed32 tags) parses to the value, not to zero."""
    handle = bytes([0x08, 0x05, (3 << 3) | I32]) + (0xDEADBEEF).to_bytes(4, "little")  # identifier 5, permission
    assert pb.ActionHandle.FromString(handle).permission == 0xDEADBEEF
    fb = bytes([(1 << 3) | I32]) + (123456).to_bytes(4, "little")
    assert pb.Feedback.FromString(fb).frame_id == 123456
