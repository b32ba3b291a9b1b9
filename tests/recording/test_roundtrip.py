"""Write a session, read it back: bit-exact PNG colour, depth to the mm, poses to 1e-12, JSON events."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.config import RecordingConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import look_at
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
from nbs_edge.recording import SessionReader, SessionWriter
from tests.recording.session_builder import build_session, make_frame


def test_rgbd_frames_round_trip_bit_exact(session):
    with SessionReader(session.path) as r:
        assert r.complete and r.recovered == r.message_count
        got = list(r.rgbd_frames("camera0"))
    assert len(got) == len(session.frames)
    for want, frame in zip(session.frames, got, strict=True):
        assert np.array_equal(frame.color, want.color)  # PNG is lossless
        assert frame.depth.dtype == np.float32 and np.array_equal(frame.depth, want.depth)  # whole mm
        assert np.allclose(frame.T_base_camera, want.T_base_camera, rtol=0, atol=1e-12)  # float64 quaternion
        assert frame.intrinsics == want.intrinsics
        assert frame.provenance == want.provenance


def test_depth_16uc1_rounds_to_the_millimetre(tmp_path):
    rng = np.random.default_rng(1)
    frame = make_frame(rng, 0, None, 5)
    depth = rng.uniform(0.1, 4.0, frame.depth.shape).astype(np.float32)
    frame = type(frame)(frame.color, depth, frame.intrinsics, frame.provenance)
    with SessionWriter(tmp_path / "a.mcap") as w:
        w.write_rgbd(frame)
    with SessionReader(tmp_path / "a.mcap") as r:
        (back,) = r.rgbd_frames("camera0")
    assert back.T_base_camera is None
    assert np.max(np.abs(back.depth.astype(np.float64) - depth)) <= 0.0005 + 1e-7
    assert np.array_equal(np.rint(back.depth.astype(np.float64) * 1000), np.rint(depth.astype(np.float64) * 1000))


def test_depth_32fc1_is_exact_and_16uc1_range_is_checked(tmp_path):
    rng = np.random.default_rng(2)
    frame = make_frame(rng, 0, None, 5)
    depth = rng.uniform(0.1, 80.0, frame.depth.shape).astype(np.float32)
    frame = type(frame)(frame.color, depth, frame.intrinsics, frame.provenance)
    with SessionWriter(tmp_path / "f.mcap", RecordingConfig(depth_encoding="32FC1")) as w:
        w.write_rgbd(frame)
    with SessionReader(tmp_path / "f.mcap") as r:
        (back,) = r.rgbd_frames("camera0")
    assert np.array_equal(back.depth, depth)
    with SessionWriter(tmp_path / "g.mcap") as w, pytest.raises(DataError, match="16UC1"):
        w.write_rgbd(frame)  # 80 m does not fit millimetres in uint16


def test_jpeg_colour_is_close(tmp_path):
    rng = np.random.default_rng(3)
    frame = make_frame(rng, 0, None, 5)
    smooth = np.repeat(np.linspace(0, 255, frame.color.shape[1], dtype=np.uint8)[None, :, None], 3, axis=2)
    smooth = np.ascontiguousarray(np.broadcast_to(smooth, frame.color.shape))
    frame = type(frame)(smooth, frame.depth, frame.intrinsics, frame.provenance)
    with SessionWriter(tmp_path / "j.mcap", RecordingConfig(color_format="jpeg", jpeg_quality=95)) as w:
        w.write_rgbd(frame)
    with SessionReader(tmp_path / "j.mcap") as r:
        assert next(r.messages(["/camera/camera0/color"])).decode().format == "jpeg"
        (back,) = r.rgbd_frames("camera0")
    assert np.mean(np.abs(back.color.astype(int) - smooth.astype(int))) < 3.0


def test_arm_states_tactile_and_events_round_trip(session):
    with SessionReader(session.path) as r:
        arms = list(r.arm_states("arm0"))
        tact = list(r.tactile_frames("tactile0"))
        events = [obj for _, obj in r.json_messages("/events")]
    assert len(arms) == len(session.arm_states)
    for want, got in zip(session.arm_states, arms, strict=True):
        assert np.array_equal(got.joint_positions, want.joint_positions)
        assert np.allclose(got.T_base_tcp, want.T_base_tcp, rtol=0, atol=1e-12)
        assert got.mode == want.mode and got.faults == want.faults and got.provenance == want.provenance
    for want, got in zip(session.tactile, tact, strict=True):
        assert np.array_equal(got.image, want.image) and got.calibration_id == want.calibration_id
        assert got.camera == want.camera and np.allclose(got.T_base_sensor, want.T_base_sensor, rtol=0, atol=1e-12)
    assert events == session.events


def test_arm_faults_and_poses_with_arbitrary_rotations(tmp_path):
    rng = np.random.default_rng(4)
    Ts = [look_at(rng.normal(size=3) * 3, rng.normal(size=3), up=(0.3, 0.1, 1.0)) for _ in range(20)]
    with SessionWriter(tmp_path / "p.mcap") as w:
        for i, T in enumerate(Ts):
            w.write_pose("base", f"thing{i}", T, 100 + i, prefix="/gt")
        w.write_arm_state(ArmState(np.zeros(6), Ts[0], ArmMode.FAULT, Provenance("arm1", 3, 99),
                                   ("overcurrent", "joint_3")))
    with SessionReader(tmp_path / "p.mcap") as r:
        poses = list(r.poses(prefix="/gt"))
        (arm,) = r.arm_states("arm1")
        assert r.count("/gt/tf") == 20 and r.count("/tf") == 1
    assert [p.child for p in poses] == [f"thing{i}" for i in range(20)]
    assert all(np.allclose(p.T, T, rtol=0, atol=1e-12) for p, T in zip(poses, Ts, strict=True))
    assert arm.mode == ArmMode.FAULT and arm.faults == ("overcurrent", "joint_3") and arm.in_fault
    assert arm.provenance.t_device_ns is None  # no device clock recorded


def test_extra_images_and_ground_truth_topics(tmp_path):
    rng = np.random.default_rng(5)
    mask = rng.integers(0, 2, (30, 40)).astype(bool)
    inst = rng.integers(0, 60000, (30, 40)).astype(np.uint16)
    aligned = rng.normal(size=(30, 40)).astype(np.float32)
    rgb = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    with SessionWriter(tmp_path / "i.mcap") as w:
        w.write_image("/gt/camera/camera0/object_mask", mask, 10, "gt/camera0")
        w.write_image("/gt/camera/camera0/instances", inst, 10, "gt/camera0")
        w.write_image("/camera/camera0/aligned_depth", aligned, 10, "camera0")
        w.write_image("/camera/camera0/overlay", rgb, 10, "camera0")
        with pytest.raises(DataError, match="RawImage encoding"):
            w.write_image("/x", np.zeros((3, 3), np.int64), 10)
    with SessionReader(tmp_path / "i.mcap") as r:
        (_, m), = r.images("/gt/camera/camera0/object_mask")
        (_, i), = r.images("/gt/camera/camera0/instances")
        (_, a), = r.images("/camera/camera0/aligned_depth")
        (_, c), = r.images("/camera/camera0/overlay")
        encodings = {t: next(r.messages([t])).decode().encoding for t in r.topics()}
    assert m.dtype == np.uint8 and np.array_equal(m, mask.astype(np.uint8))
    assert i.dtype == np.uint16 and np.array_equal(i, inst)
    assert a.dtype == np.float32 and np.array_equal(a, aligned)
    assert np.array_equal(c, rgb)
    assert encodings == {"/gt/camera/camera0/object_mask": "mono8", "/gt/camera/camera0/instances": "mono16",
                         "/camera/camera0/aligned_depth": "32FC1", "/camera/camera0/overlay": "rgb8"}


def test_ground_truth_frames_use_their_own_topics_and_frame_ids(tmp_path):
    rng = np.random.default_rng(6)
    T = look_at([1.0, 0.2, 0.5], [0, 0, 0])
    with SessionWriter(tmp_path / "g.mcap") as w:
        w.write_rgbd(make_frame(rng, 0, T, 50), "camera0", prefix="/gt")
    with SessionReader(tmp_path / "g.mcap") as r:
        assert r.topics() == ["/gt/camera/camera0/calibration", "/gt/camera/camera0/color",
                              "/gt/camera/camera0/depth", "/gt/camera/camera0/pose", "/gt/tf"]
        (pose,) = r.poses(prefix="/gt")
        (frame,) = r.rgbd_frames("camera0", prefix="/gt")
    assert pose.child == "gt/camera0" and pose.parent == "base"
    assert np.allclose(frame.T_base_camera, T, rtol=0, atol=1e-12)


def test_summary_topics_counts_span_schemas_and_metadata(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=3, period_ns=1_000_000)
    with SessionWriter(tmp_path / "m.mcap", metadata={"config": "a = 1"}) as w:
        w.write_json("/metrics", {"step": 1, "loss": float("nan"), "psnr": np.float32(20.5),
                                  "hist": np.arange(3)}, 5, "nbs.Metrics")
        with pytest.raises(DataError, match="already carries"):
            w.write_json("/metrics", {"x": 1}, 6, "nbs.Other")
    with SessionReader(s.path) as r:
        counts = {t.topic: t.count for t in r.topic_info()}  # /tf: the arm's tcp per view; the readings' own poses
        assert counts["/camera/camera0/color"] == 3 and counts["/tf"] == 3 and counts["/events"] == 3
        assert counts["/camera/camera0/pose"] == 3 and counts["/tactile/tactile0/pose"] == 3
        assert counts["/arm/arm0/tcp_pose"] == 3
        first = min(f.provenance.t_host_ns for f in s.frames) - 1000  # the arm state comes first
        last = max(f.provenance.t_host_ns for f in s.frames) + 10_000  # the event comes last
        assert r.time_span_ns == (first, last)
        assert r.schemas["foxglove.CompressedImage"] == "protobuf" and r.schemas["nbs.Event"] == "jsonschema"
    with SessionReader(tmp_path / "m.mcap") as r:
        assert r.metadata() == {"session": {"config": "a = 1"}, "clock": {
            "wall_minus_monotonic_ns": str(w.clock_offset_ns), "log_time": r.metadata()["clock"]["log_time"]}}
        ((_, obj),) = r.json_messages("/metrics")
    assert obj == {"step": 1, "loss": "NaN", "psnr": 20.5, "hist": [0, 1, 2]}


def test_closed_writer_and_bad_timestamps_are_errors(tmp_path):
    w = SessionWriter(tmp_path / "c.mcap")
    with pytest.raises(DataError, match="negative"):
        w.write_json("/events", {"kind": "x"}, -5)
    w.close()
    w.close()  # idempotent
    with pytest.raises(DataError, match="closed"):
        w.write_json("/events", {"kind": "x"}, 5)
    with pytest.raises(DataError, match="already exists"):
        SessionWriter(tmp_path / "c.mcap", overwrite=False)
    assert SessionReader(tmp_path / "c.mcap").complete  # untouched


def test_a_bad_frame_writes_nothing(tmp_path):
    rng = np.random.default_rng(7)
    good = make_frame(rng, 0, look_at([1, 0, 1], [0, 0, 0]), 5)
    bad = type(good)(good.color, np.full_like(good.depth, 70.0), good.intrinsics, good.provenance,
                     good.T_base_camera)
    with SessionWriter(tmp_path / "b.mcap") as w:
        with pytest.raises(DataError):
            w.write_rgbd(bad)
        w.write_rgbd(good)
    with SessionReader(tmp_path / "b.mcap") as r:
        assert r.count("/camera/camera0/pose") == 1 and r.count("/camera/camera0/calibration") == 1


@pytest.mark.parametrize("truncate", [False, True])
def test_messages_come_in_log_time_order_across_chunks(tmp_path, truncate):
    """Devices log out of order (late arrivals); readers merge chunks by log time, finished or not."""
    rng = np.random.default_rng(8)
    times = rng.permutation(200) * 1000 + 10
    with SessionWriter(tmp_path / "o.mcap", RecordingConfig(chunk_size_bytes=2048)) as w:
        for t in times:
            w.write_event("tick", f"t={t}", t_ns=int(t), pad="x" * 40)
    path = tmp_path / "o.mcap"
    if truncate:
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * 0.7)])
    with SessionReader(path) as r:
        assert r.complete is not truncate
        got = [m.log_time_ns for m in r.messages()]
        window = [m.log_time_ns for m in r.messages(start_ns=50_000, end_ns=90_000)]
        events = [obj for _, obj in r.json_messages("/events")]
    assert got == sorted(got) and len(got) == r.recovered
    if not truncate:
        assert got == sorted(times.tolist())
    assert window == [t for t in got if 50_000 <= t < 90_000]
    assert events[0]["kind"] == "tick" and events[0]["message"] == f"t={got[0]}" and events[0]["data"]["pad"]


def test_files_of_earlier_versions_read_as_before(tmp_path):
    """Before the clock record and the pose topics: monotonic log_time, poses on /tf with the exact-matrix field."""
    from mcap.writer import Writer

    from nbs_edge.recording import codec
    from nbs_edge.recording.schemas import protobuf_schema_data

    rng = np.random.default_rng(9)
    T = look_at(rng.normal(size=3) * 2, rng.normal(size=3), up=(0.2, 0.1, 1.0))
    frame = make_frame(rng, 0, T, 77)
    t = frame.provenance.t_host_ns
    exact = codec._EXACT_TAG + T.astype("<f8").tobytes()  # what earlier versions appended to a FrameTransform
    with open(tmp_path / "old.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        chans = {}
        for topic, schema in (("/tf", "foxglove.FrameTransform"), ("/camera/camera0/calibration",
                              "foxglove.CameraCalibration"), ("/camera/camera0/depth", "foxglove.RawImage"),
                              ("/camera/camera0/color", "foxglove.CompressedImage")):
            sid = w.register_schema(schema, "protobuf", protobuf_schema_data(schema))
            chans[topic] = w.register_channel(topic, "protobuf", sid)
        for topic, data in (("/tf", codec.encode_transform("base", "camera0", T, t) + exact),
                            ("/camera/camera0/calibration", codec.encode_calibration(frame.intrinsics, "camera0", t)),
                            ("/camera/camera0/depth", codec.encode_depth(frame.depth, "16UC1", "camera0", t)),
                            ("/camera/camera0/color", codec.encode_color(frame.color, "png", 90, "camera0", t))):
            w.add_message(chans[topic], log_time=t, data=data, publish_time=frame.provenance.t_device_ns or t,
                          sequence=frame.provenance.seq)
        w.finish()
    with SessionReader(tmp_path / "old.mcap") as r:
        assert r.clock_offset_ns == 0
        (back,) = r.rgbd_frames("camera0")
        (pose,) = r.camera_poses("camera0")
    assert np.array_equal(back.T_base_camera, T) and np.array_equal(pose.T, T)  # the exact field, bit-exact
    assert back.provenance == frame.provenance
