"""What Foxglove needs: self-describing protobuf schemas, the well-known schema names and encodings,
log_time = wall-clock host time, the message's own timestamp = monotonic host time, publish_time = device time."""

from __future__ import annotations

import json
import time

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from nbs_edge.geometry import matrix_to_quat


def test_a_generic_protobuf_reader_decodes_every_message(session):
    """Decode with the schema stored in the file only (as Foxglove does), not with our classes."""
    decoded: dict[str, list] = {}
    with open(session.path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        offset = int(next(m for m in reader.iter_metadata() if m.name == "clock").metadata["wall_minus_monotonic_ns"])
        for schema, channel, message, proto in reader.iter_decoded_messages(
                topics=["/camera/camera0/color", "/camera/camera0/depth", "/camera/camera0/calibration", "/tf",
                        "/camera/camera0/pose", "/arm/arm0/joint_states"]):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            decoded.setdefault(channel.topic, []).append((message, proto))
    msg, color = decoded["/camera/camera0/color"][0]
    assert color.format == "png" and color.frame_id == "camera0"
    assert color.timestamp.ToNanoseconds() == session.frames[0].provenance.t_host_ns  # monotonic, as read
    assert msg.log_time == session.frames[0].provenance.t_host_ns + offset  # wall clock
    assert msg.log_time > time.time_ns() - time.monotonic_ns()  # after this machine booted, not 1970
    assert msg.publish_time == session.frames[0].provenance.t_device_ns
    _, depth = decoded["/camera/camera0/depth"][0]
    assert depth.encoding == "16UC1" and depth.step == 2 * depth.width
    mm = np.frombuffer(depth.data, "<u2").reshape(depth.height, depth.width)
    assert np.array_equal(mm, np.rint(session.frames[0].depth * 1000).astype(np.uint16))
    _, calib = decoded["/camera/camera0/calibration"][0]
    assert list(calib.K) == session.frames[0].intrinsics.K.ravel().tolist()
    assert calib.distortion_model == "plumb_bob" and len(calib.P) == 12
    tfs = [p for _, p in decoded["/tf"]]
    _, cam_pose = decoded["/camera/camera0/pose"][0]
    T = session.frames[0].T_base_camera
    assert cam_pose.frame_id == "base"
    p, o = cam_pose.pose.position, cam_pose.pose.orientation
    assert np.allclose([p.x, p.y, p.z], T[:3, 3])
    q = matrix_to_quat(T[:3, :3])
    assert np.allclose(np.abs(np.dot([o.x, o.y, o.z, o.w], q)), 1.0)
    assert {(p.parent_frame_id, p.child_frame_id) for p in tfs} == {("base", "arm0/tcp")}  # no arm tree set here
    _, joints = decoded["/arm/arm0/joint_states"][0]
    assert [j.name for j in joints.joints] == [f"joint_{i}" for i in range(1, 8)]
    assert [j.position for j in joints.joints] == session.arm_states[0].joint_positions.tolist()


def test_json_channels_carry_a_json_schema(session):
    with open(session.path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    for topic in ("/events", "/arm/arm0/status", "/tactile/tactile0/meta"):
        ch = channels[topic]
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        parsed = json.loads(schema.data)
        assert parsed["type"] == "object" and parsed["title"] == schema.name
    assert summary.schemas[channels["/events"].schema_id].name == "nbs.Event"
