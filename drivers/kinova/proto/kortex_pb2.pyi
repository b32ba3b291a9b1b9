from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ErrorCodes(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ERROR_NONE: _ClassVar[ErrorCodes]
    ERROR_PROTOCOL_SERVER: _ClassVar[ErrorCodes]
    ERROR_PROTOCOL_CLIENT: _ClassVar[ErrorCodes]
    ERROR_DEVICE: _ClassVar[ErrorCodes]
    ERROR_INTERNAL: _ClassVar[ErrorCodes]

class JointTrajectoryConstraintType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    JOINT_CONSTRAINT_UNSPECIFIED: _ClassVar[JointTrajectoryConstraintType]
    JOINT_CONSTRAINT_DURATION: _ClassVar[JointTrajectoryConstraintType]
    JOINT_CONSTRAINT_SPEED: _ClassVar[JointTrajectoryConstraintType]

class ActionType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACTION_TYPE_UNSPECIFIED: _ClassVar[ActionType]
    REACH_POSE: _ClassVar[ActionType]
    REACH_JOINT_ANGLES: _ClassVar[ActionType]

class ActionEvent(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACTION_EVENT_UNSPECIFIED: _ClassVar[ActionEvent]
    ACTION_END: _ClassVar[ActionEvent]
    ACTION_ABORT: _ClassVar[ActionEvent]
    ACTION_PAUSE: _ClassVar[ActionEvent]
    ACTION_START: _ClassVar[ActionEvent]
    ACTION_PREPROCESS_START: _ClassVar[ActionEvent]
    ACTION_PREPROCESS_ABORT: _ClassVar[ActionEvent]
    ACTION_PREPROCESS_END: _ClassVar[ActionEvent]
    ACTION_POSTPROCESS_START: _ClassVar[ActionEvent]
    ACTION_POSTPROCESS_ABORT: _ClassVar[ActionEvent]
    ACTION_POSTPROCESS_END: _ClassVar[ActionEvent]
    ACTION_FEEDBACK: _ClassVar[ActionEvent]

class ServoingMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SERVOING_MODE_UNSPECIFIED: _ClassVar[ServoingMode]
    SINGLE_LEVEL_SERVOING: _ClassVar[ServoingMode]
    LOW_LEVEL_SERVOING: _ClassVar[ServoingMode]
    BYPASS_SERVOING: _ClassVar[ServoingMode]

class ArmState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ARMSTATE_UNSPECIFIED: _ClassVar[ArmState]
    ARMSTATE_BASE_INITIALIZATION: _ClassVar[ArmState]
    ARMSTATE_IDLE: _ClassVar[ArmState]
    ARMSTATE_INITIALIZATION: _ClassVar[ArmState]
    ARMSTATE_IN_FAULT: _ClassVar[ArmState]
    ARMSTATE_MAINTENANCE: _ClassVar[ArmState]
    ARMSTATE_SERVOING_LOW_LEVEL: _ClassVar[ArmState]
    ARMSTATE_SERVOING_READY: _ClassVar[ArmState]
    ARMSTATE_SERVOING_PLAYING_SEQUENCE: _ClassVar[ArmState]
    ARMSTATE_SERVOING_MANUALLY_CONTROLLED: _ClassVar[ArmState]
    ARMSTATE_BRAKE_RELEASING: _ClassVar[ArmState]
ERROR_NONE: ErrorCodes
ERROR_PROTOCOL_SERVER: ErrorCodes
ERROR_PROTOCOL_CLIENT: ErrorCodes
ERROR_DEVICE: ErrorCodes
ERROR_INTERNAL: ErrorCodes
JOINT_CONSTRAINT_UNSPECIFIED: JointTrajectoryConstraintType
JOINT_CONSTRAINT_DURATION: JointTrajectoryConstraintType
JOINT_CONSTRAINT_SPEED: JointTrajectoryConstraintType
ACTION_TYPE_UNSPECIFIED: ActionType
REACH_POSE: ActionType
REACH_JOINT_ANGLES: ActionType
ACTION_EVENT_UNSPECIFIED: ActionEvent
ACTION_END: ActionEvent
ACTION_ABORT: ActionEvent
ACTION_PAUSE: ActionEvent
ACTION_START: ActionEvent
ACTION_PREPROCESS_START: ActionEvent
ACTION_PREPROCESS_ABORT: ActionEvent
ACTION_PREPROCESS_END: ActionEvent
ACTION_POSTPROCESS_START: ActionEvent
ACTION_POSTPROCESS_ABORT: ActionEvent
ACTION_POSTPROCESS_END: ActionEvent
ACTION_FEEDBACK: ActionEvent
SERVOING_MODE_UNSPECIFIED: ServoingMode
SINGLE_LEVEL_SERVOING: ServoingMode
LOW_LEVEL_SERVOING: ServoingMode
BYPASS_SERVOING: ServoingMode
ARMSTATE_UNSPECIFIED: ArmState
ARMSTATE_BASE_INITIALIZATION: ArmState
ARMSTATE_IDLE: ArmState
ARMSTATE_INITIALIZATION: ArmState
ARMSTATE_IN_FAULT: ArmState
ARMSTATE_MAINTENANCE: ArmState
ARMSTATE_SERVOING_LOW_LEVEL: ArmState
ARMSTATE_SERVOING_READY: ArmState
ARMSTATE_SERVOING_PLAYING_SEQUENCE: ArmState
ARMSTATE_SERVOING_MANUALLY_CONTROLLED: ArmState
ARMSTATE_BRAKE_RELEASING: ArmState

class Header(_message.Message):
    __slots__ = ("frame_info", "message_info", "service_info", "payload_info")
    FRAME_INFO_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_INFO_FIELD_NUMBER: _ClassVar[int]
    SERVICE_INFO_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_INFO_FIELD_NUMBER: _ClassVar[int]
    frame_info: int
    message_info: int
    service_info: int
    payload_info: int
    def __init__(self, frame_info: _Optional[int] = ..., message_info: _Optional[int] = ..., service_info: _Optional[int] = ..., payload_info: _Optional[int] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("header", "payload")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    header: Header
    payload: bytes
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., payload: _Optional[bytes] = ...) -> None: ...

class Error(_message.Message):
    __slots__ = ("error_code", "error_sub_code", "error_sub_string")
    ERROR_CODE_FIELD_NUMBER: _ClassVar[int]
    ERROR_SUB_CODE_FIELD_NUMBER: _ClassVar[int]
    ERROR_SUB_STRING_FIELD_NUMBER: _ClassVar[int]
    error_code: ErrorCodes
    error_sub_code: int
    error_sub_string: str
    def __init__(self, error_code: _Optional[_Union[ErrorCodes, str]] = ..., error_sub_code: _Optional[int] = ..., error_sub_string: _Optional[str] = ...) -> None: ...

class Empty(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class NotificationOptions(_message.Message):
    __slots__ = ("type", "rate_m_sec", "threshold_value")
    TYPE_FIELD_NUMBER: _ClassVar[int]
    RATE_M_SEC_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_VALUE_FIELD_NUMBER: _ClassVar[int]
    type: int
    rate_m_sec: int
    threshold_value: float
    def __init__(self, type: _Optional[int] = ..., rate_m_sec: _Optional[int] = ..., threshold_value: _Optional[float] = ...) -> None: ...

class NotificationHandle(_message.Message):
    __slots__ = ("identifier",)
    IDENTIFIER_FIELD_NUMBER: _ClassVar[int]
    identifier: int
    def __init__(self, identifier: _Optional[int] = ...) -> None: ...

class Timestamp(_message.Message):
    __slots__ = ("sec", "usec")
    SEC_FIELD_NUMBER: _ClassVar[int]
    USEC_FIELD_NUMBER: _ClassVar[int]
    sec: int
    usec: int
    def __init__(self, sec: _Optional[int] = ..., usec: _Optional[int] = ...) -> None: ...

class CreateSessionInfo(_message.Message):
    __slots__ = ("username", "session_inactivity_timeout", "password", "connection_inactivity_timeout")
    USERNAME_FIELD_NUMBER: _ClassVar[int]
    SESSION_INACTIVITY_TIMEOUT_FIELD_NUMBER: _ClassVar[int]
    PASSWORD_FIELD_NUMBER: _ClassVar[int]
    CONNECTION_INACTIVITY_TIMEOUT_FIELD_NUMBER: _ClassVar[int]
    username: str
    session_inactivity_timeout: int
    password: str
    connection_inactivity_timeout: int
    def __init__(self, username: _Optional[str] = ..., session_inactivity_timeout: _Optional[int] = ..., password: _Optional[str] = ..., connection_inactivity_timeout: _Optional[int] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("x", "y", "z", "theta_x", "theta_y", "theta_z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    THETA_X_FIELD_NUMBER: _ClassVar[int]
    THETA_Y_FIELD_NUMBER: _ClassVar[int]
    THETA_Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    theta_x: float
    theta_y: float
    theta_z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., theta_x: _Optional[float] = ..., theta_y: _Optional[float] = ..., theta_z: _Optional[float] = ...) -> None: ...

class CartesianSpeed(_message.Message):
    __slots__ = ("translation", "orientation")
    TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    translation: float
    orientation: float
    def __init__(self, translation: _Optional[float] = ..., orientation: _Optional[float] = ...) -> None: ...

class CartesianTrajectoryConstraint(_message.Message):
    __slots__ = ("speed", "duration")
    SPEED_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    speed: CartesianSpeed
    duration: float
    def __init__(self, speed: _Optional[_Union[CartesianSpeed, _Mapping]] = ..., duration: _Optional[float] = ...) -> None: ...

class ConstrainedPose(_message.Message):
    __slots__ = ("target_pose", "constraint")
    TARGET_POSE_FIELD_NUMBER: _ClassVar[int]
    CONSTRAINT_FIELD_NUMBER: _ClassVar[int]
    target_pose: Pose
    constraint: CartesianTrajectoryConstraint
    def __init__(self, target_pose: _Optional[_Union[Pose, _Mapping]] = ..., constraint: _Optional[_Union[CartesianTrajectoryConstraint, _Mapping]] = ...) -> None: ...

class JointAngle(_message.Message):
    __slots__ = ("joint_identifier", "value")
    JOINT_IDENTIFIER_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    joint_identifier: int
    value: float
    def __init__(self, joint_identifier: _Optional[int] = ..., value: _Optional[float] = ...) -> None: ...

class JointAngles(_message.Message):
    __slots__ = ("joint_angles",)
    JOINT_ANGLES_FIELD_NUMBER: _ClassVar[int]
    joint_angles: _containers.RepeatedCompositeFieldContainer[JointAngle]
    def __init__(self, joint_angles: _Optional[_Iterable[_Union[JointAngle, _Mapping]]] = ...) -> None: ...

class JointTrajectoryConstraint(_message.Message):
    __slots__ = ("type", "value")
    TYPE_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    type: JointTrajectoryConstraintType
    value: float
    def __init__(self, type: _Optional[_Union[JointTrajectoryConstraintType, str]] = ..., value: _Optional[float] = ...) -> None: ...

class ConstrainedJointAngles(_message.Message):
    __slots__ = ("joint_angles", "constraint")
    JOINT_ANGLES_FIELD_NUMBER: _ClassVar[int]
    CONSTRAINT_FIELD_NUMBER: _ClassVar[int]
    joint_angles: JointAngles
    constraint: JointTrajectoryConstraint
    def __init__(self, joint_angles: _Optional[_Union[JointAngles, _Mapping]] = ..., constraint: _Optional[_Union[JointTrajectoryConstraint, _Mapping]] = ...) -> None: ...

class IKData(_message.Message):
    __slots__ = ("cartesian_pose", "guess")
    CARTESIAN_POSE_FIELD_NUMBER: _ClassVar[int]
    GUESS_FIELD_NUMBER: _ClassVar[int]
    cartesian_pose: Pose
    guess: JointAngles
    def __init__(self, cartesian_pose: _Optional[_Union[Pose, _Mapping]] = ..., guess: _Optional[_Union[JointAngles, _Mapping]] = ...) -> None: ...

class ActionHandle(_message.Message):
    __slots__ = ("identifier", "action_type", "permission")
    IDENTIFIER_FIELD_NUMBER: _ClassVar[int]
    ACTION_TYPE_FIELD_NUMBER: _ClassVar[int]
    PERMISSION_FIELD_NUMBER: _ClassVar[int]
    identifier: int
    action_type: ActionType
    permission: int
    def __init__(self, identifier: _Optional[int] = ..., action_type: _Optional[_Union[ActionType, str]] = ..., permission: _Optional[int] = ...) -> None: ...

class RequestedActionType(_message.Message):
    __slots__ = ("action_type",)
    ACTION_TYPE_FIELD_NUMBER: _ClassVar[int]
    action_type: ActionType
    def __init__(self, action_type: _Optional[_Union[ActionType, str]] = ...) -> None: ...

class Action(_message.Message):
    __slots__ = ("handle", "name", "application_data", "reach_pose", "reach_joint_angles")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    APPLICATION_DATA_FIELD_NUMBER: _ClassVar[int]
    REACH_POSE_FIELD_NUMBER: _ClassVar[int]
    REACH_JOINT_ANGLES_FIELD_NUMBER: _ClassVar[int]
    handle: ActionHandle
    name: str
    application_data: str
    reach_pose: ConstrainedPose
    reach_joint_angles: ConstrainedJointAngles
    def __init__(self, handle: _Optional[_Union[ActionHandle, _Mapping]] = ..., name: _Optional[str] = ..., application_data: _Optional[str] = ..., reach_pose: _Optional[_Union[ConstrainedPose, _Mapping]] = ..., reach_joint_angles: _Optional[_Union[ConstrainedJointAngles, _Mapping]] = ...) -> None: ...

class ActionList(_message.Message):
    __slots__ = ("action_list",)
    ACTION_LIST_FIELD_NUMBER: _ClassVar[int]
    action_list: _containers.RepeatedCompositeFieldContainer[Action]
    def __init__(self, action_list: _Optional[_Iterable[_Union[Action, _Mapping]]] = ...) -> None: ...

class ActionNotification(_message.Message):
    __slots__ = ("action_event", "handle", "timestamp", "abort_details")
    ACTION_EVENT_FIELD_NUMBER: _ClassVar[int]
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    ABORT_DETAILS_FIELD_NUMBER: _ClassVar[int]
    action_event: ActionEvent
    handle: ActionHandle
    timestamp: Timestamp
    abort_details: int
    def __init__(self, action_event: _Optional[_Union[ActionEvent, str]] = ..., handle: _Optional[_Union[ActionHandle, _Mapping]] = ..., timestamp: _Optional[_Union[Timestamp, _Mapping]] = ..., abort_details: _Optional[int] = ...) -> None: ...

class ServoingModeInformation(_message.Message):
    __slots__ = ("servoing_mode",)
    SERVOING_MODE_FIELD_NUMBER: _ClassVar[int]
    servoing_mode: ServoingMode
    def __init__(self, servoing_mode: _Optional[_Union[ServoingMode, str]] = ...) -> None: ...

class ArmStateInformation(_message.Message):
    __slots__ = ("active_state",)
    ACTIVE_STATE_FIELD_NUMBER: _ClassVar[int]
    active_state: ArmState
    def __init__(self, active_state: _Optional[_Union[ArmState, str]] = ...) -> None: ...

class ArmStateNotification(_message.Message):
    __slots__ = ("active_state", "timestamp")
    ACTIVE_STATE_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    active_state: ArmState
    timestamp: Timestamp
    def __init__(self, active_state: _Optional[_Union[ArmState, str]] = ..., timestamp: _Optional[_Union[Timestamp, _Mapping]] = ...) -> None: ...

class BaseFeedback(_message.Message):
    __slots__ = ("active_state", "tool_pose_x", "tool_pose_y", "tool_pose_z", "tool_pose_theta_x", "tool_pose_theta_y", "tool_pose_theta_z")
    ACTIVE_STATE_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_X_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_Y_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_Z_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_THETA_X_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_THETA_Y_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_THETA_Z_FIELD_NUMBER: _ClassVar[int]
    active_state: ArmState
    tool_pose_x: float
    tool_pose_y: float
    tool_pose_z: float
    tool_pose_theta_x: float
    tool_pose_theta_y: float
    tool_pose_theta_z: float
    def __init__(self, active_state: _Optional[_Union[ArmState, str]] = ..., tool_pose_x: _Optional[float] = ..., tool_pose_y: _Optional[float] = ..., tool_pose_z: _Optional[float] = ..., tool_pose_theta_x: _Optional[float] = ..., tool_pose_theta_y: _Optional[float] = ..., tool_pose_theta_z: _Optional[float] = ...) -> None: ...

class ActuatorFeedback(_message.Message):
    __slots__ = ("command_id", "status_flags", "jitter_comm", "position", "velocity", "torque", "current_motor")
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    STATUS_FLAGS_FIELD_NUMBER: _ClassVar[int]
    JITTER_COMM_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    CURRENT_MOTOR_FIELD_NUMBER: _ClassVar[int]
    command_id: int
    status_flags: int
    jitter_comm: int
    position: float
    velocity: float
    torque: float
    current_motor: float
    def __init__(self, command_id: _Optional[int] = ..., status_flags: _Optional[int] = ..., jitter_comm: _Optional[int] = ..., position: _Optional[float] = ..., velocity: _Optional[float] = ..., torque: _Optional[float] = ..., current_motor: _Optional[float] = ...) -> None: ...

class Feedback(_message.Message):
    __slots__ = ("frame_id", "base", "actuators")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    BASE_FIELD_NUMBER: _ClassVar[int]
    ACTUATORS_FIELD_NUMBER: _ClassVar[int]
    frame_id: int
    base: BaseFeedback
    actuators: _containers.RepeatedCompositeFieldContainer[ActuatorFeedback]
    def __init__(self, frame_id: _Optional[int] = ..., base: _Optional[_Union[BaseFeedback, _Mapping]] = ..., actuators: _Optional[_Iterable[_Union[ActuatorFeedback, _Mapping]]] = ...) -> None: ...
