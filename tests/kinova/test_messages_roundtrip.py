"""Every message nbs-edge uses survives request framing -> TCP record -> deframer -> decode -> parse."""

from __future__ import annotations

import pytest

from nbs_edge.drivers.kinova.codec import (
    FUNCTIONS,
    TOPICS,
    FrameHeader,
    FrameType,
    KortexFrame,
    TcpDeframer,
    decode_frame,
    encode_tcp,
)
from nbs_edge.drivers.kinova.proto import pb


def _joint_angles() -> pb.JointAngles:
    return pb.JointAngles(joint_angles=[pb.JointAngle(joint_identifier=i, value=10.5 * i + 0.25) for i in range(7)])


def _pose() -> pb.Pose:
    return pb.Pose(x=0.4566, y=0.00135, z=0.4337, theta_x=90.0, theta_y=-0.5, theta_z=90.0)


def _action() -> pb.Action:
    a = pb.Action(name="nbs_reach", application_data="x")
    a.handle.identifier, a.handle.action_type = 3, pb.REACH_POSE
    a.reach_pose.target_pose.CopyFrom(_pose())
    a.reach_pose.constraint.speed.translation = 0.1
    a.reach_pose.constraint.speed.orientation = 30.0
    return a


def _feedback() -> pb.Feedback:
    fb = pb.Feedback(frame_id=77)
    fb.base.active_state = pb.ARMSTATE_SERVOING_READY
    fb.base.tool_pose_x, fb.base.tool_pose_theta_z = 0.5, 90.0
    for i in range(7):
        fb.actuators.add(command_id=i, status_flags=0xFFFFFFFF, position=12.5 * i, velocity=-1.5, torque=0.25)
    return fb


SAMPLES = {
    pb.CreateSessionInfo: pb.CreateSessionInfo(username="u", password="p", session_inactivity_timeout=60000,
                                               connection_inactivity_timeout=2000),
    pb.Empty: pb.Empty(),
    pb.ActionHandle: pb.ActionHandle(identifier=9, action_type=pb.REACH_JOINT_ANGLES, permission=7),
    pb.Action: _action(),
    pb.RequestedActionType: pb.RequestedActionType(action_type=pb.REACH_JOINT_ANGLES),
    pb.ActionList: pb.ActionList(action_list=[_action(), pb.Action(name="Home")]),
    pb.NotificationOptions: pb.NotificationOptions(type=3, rate_m_sec=100, threshold_value=0.5),
    pb.NotificationHandle: pb.NotificationHandle(identifier=0xFFFF),
    pb.ConstrainedPose: _action().reach_pose,
    pb.ConstrainedJointAngles: pb.ConstrainedJointAngles(
        joint_angles=_joint_angles(), constraint=pb.JointTrajectoryConstraint(type=pb.JOINT_CONSTRAINT_SPEED, value=20)),
    pb.ServoingModeInformation: pb.ServoingModeInformation(servoing_mode=pb.SINGLE_LEVEL_SERVOING),
    pb.Pose: _pose(),
    pb.JointAngles: _joint_angles(),
    pb.ArmStateInformation: pb.ArmStateInformation(active_state=pb.ARMSTATE_IN_FAULT),
    pb.IKData: pb.IKData(cartesian_pose=_pose(), guess=_joint_angles()),
    pb.Feedback: _feedback(),
    pb.ActionNotification: pb.ActionNotification(action_event=pb.ACTION_ABORT, handle=pb.ActionHandle(identifier=5),
                                                 timestamp=pb.Timestamp(sec=1, usec=2), abort_details=22),
    pb.ArmStateNotification: pb.ArmStateNotification(active_state=pb.ARMSTATE_IN_FAULT,
                                                     timestamp=pb.Timestamp(sec=3)),
    pb.Error: pb.Error(error_code=pb.ERROR_DEVICE, error_sub_code=4095, error_sub_string="why"),
}

CASES = [(f"{fn.name}:{kind}", fn.uid, ftype, msg_type)
         for fn in FUNCTIONS.values()
         for kind, ftype, msg_type in (("request", FrameType.REQUEST, fn.request),
                                       ("response", FrameType.RESPONSE, fn.response))]
CASES += [(f"topic:{t.__name__}", uid, FrameType.NOTIFICATION, t) for uid, t in TOPICS.items()]
CASES += [("error", 0x20030, FrameType.RESPONSE, pb.Error)]


def test_every_message_type_has_a_sample():
    used = {c[3] for c in CASES}
    assert used <= set(SAMPLES), used - set(SAMPLES)


@pytest.mark.parametrize("uid,ftype,msg_type", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_round_trip(uid, ftype, msg_type):
    msg = SAMPLES[msg_type]
    header = FrameHeader.for_uid(ftype, uid, message_id=0xFFFE, session_id=0x1234, error_code=0)
    record = encode_tcp(KortexFrame(header, msg.SerializeToString()))
    (body,) = TcpDeframer().feed(record)
    frame = decode_frame(body)
    assert frame.header.uid == uid and frame.header.message_id == 0xFFFE and frame.header.session_id == 0x1234
    assert frame.header.frame_type == ftype
    assert frame.parse(msg_type) == msg
