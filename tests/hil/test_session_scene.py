"""The session MCAP of a whole run explains itself in Foxglove: checked with the independent ``mcap``
reader and the schemas stored in the file (as Foxglove reads it), not with our reader or classes."""

from __future__ import annotations

import asyncio
import json
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from nbs_edge.splat.ply import load_ply
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config

LAYOUT = Path(__file__).resolve().parents[2] / "examples" / "foxglove-layout.json"
SECRET = "hunter2-not-in-any-file"


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):  # noqa: ANN001, ANN201
        return json.loads if message_encoding == "json" else None


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = tiny_config(recording={"splat_every": 60}, supervisor={"eval_every": 60},
                      arm={"password": SECRET, "username": "admin"})
    out = tmp_path_factory.mktemp("scene") / "session"
    t0 = time.time_ns()
    sup = Supervisor(cfg, out, progress=False)
    outcome = asyncio.run(sup.run())
    assert outcome.exit_code == 0, outcome.reason
    with open(out / "session.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        decoded = defaultdict(list)
        for schema, channel, message, proto in reader.iter_decoded_messages():
            decoded[channel.topic].append((schema.name, message, proto))
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return cfg, out, sup, summary, decoded, attachments, metadata, (t0, time.time_ns())


def test_the_3d_panel_topics_have_foxglove_schemas(run):
    _, _, _, summary, decoded, _, _, _ = run
    schema_of = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    want = {"/splat": "foxglove.PointCloud", "/selection/scene": "foxglove.SceneUpdate",
            "/views/scene": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform", "/log": "foxglove.Log",
            "/camera/camera0/color": "foxglove.CompressedImage", "/camera/camera0/pose": "foxglove.PoseInFrame",
            "/arm/arm0/tcp_pose": "foxglove.PoseInFrame", "/arm/arm0/joint_states": "foxglove.JointStates",
            "/metrics": "nbs.Metrics", "/robot_description": "std_msgs/String"}
    for topic, name in want.items():
        assert schema_of.get(topic) == name, topic
    for topic in want:
        assert decoded[topic], f"{topic}: no message"
    # the metrics are a time series: one every recording.metrics_every steps, with the loss terms
    steps = [m["step"] for _, _, m in decoded["/metrics"]]
    assert len(steps) >= 5 and steps == sorted(steps)
    assert all("loss" in m and "gaussians" in m and "steps_per_s" in m for _, _, m in decoded["/metrics"])


def test_one_tf_tree_with_one_root_holds_every_frame_drawn(run):
    cfg, _, _, _, decoded, attachments, _, _ = run
    parents: dict[str, set[str]] = defaultdict(set)
    for _, _, tf in decoded["/tf"]:
        parents[tf.child_frame_id].add(tf.parent_frame_id)
    assert all(len(p) == 1 for p in parents.values()), {c: p for c, p in parents.items() if len(p) > 1}
    parent = {c: next(iter(p)) for c, p in parents.items()}
    roots = {p for p in parent.values() if p not in parent}
    assert roots == {"base"}

    def root_of(frame: str) -> str:
        seen = set()
        while frame in parent:
            assert frame not in seen, f"cycle through {frame}"
            seen.add(frame)
            frame = parent[frame]
        return frame

    # base -> base_link -> Gen3 links -> tcp -> camera (hand-eye)
    assert parent["base_link"] == "base" and parent["arm0/tcp"] == "end_effector_link"
    assert parent["camera0"] == "arm0/tcp"
    links = {link.get("name") for link in ET.fromstring(attachments["gen3.urdf"].data).iter("link")}
    assert links <= set(parent) | {"base"}, "every URDF link is a TF frame"
    frame_ids = set()
    for topic in ("/camera/camera0/color", "/camera/camera0/depth", "/camera/camera0/calibration"):
        frame_ids |= {m.frame_id for _, _, m in decoded[topic]}
    frame_ids |= {m.frame_id for _, _, m in decoded["/splat"]}
    frame_ids |= {e.frame_id for topic in ("/selection/scene", "/views/scene") for _, _, m in decoded[topic]
                  for e in m.entities}
    assert frame_ids == {"camera0", "base"}
    assert all(root_of(f) == "base" for f in frame_ids)
    # at each arm state the tree reproduces the measured TCP pose (FK of the joints, then the residual)
    for _, msg, pose in decoded["/arm/arm0/tcp_pose"]:
        edges = {tf.child_frame_id: tf for _, m, tf in decoded["/tf"] if m.log_time == msg.log_time}
        T, frame = np.eye(4), "arm0/tcp"
        while frame != "base":
            T = _matrix(edges[frame].translation, edges[frame].rotation) @ T
            frame = edges[frame].parent_frame_id
        assert pose.frame_id == "base"
        assert np.allclose(T, _matrix(pose.pose.position, pose.pose.orientation), atol=1e-9)


def _matrix(t, q) -> np.ndarray:  # noqa: ANN001 - foxglove Vector3 / Quaternion
    x, y, z, w = q.x, q.y, q.z, q.w
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [t.x, t.y, t.z]
    return T


def test_the_splat_selection_and_model_are_in_the_recording(run):
    cfg, out, sup, _, decoded, attachments, _, _ = run
    clouds = decoded["/splat"]
    assert len(clouds) >= 3  # every splat_every steps and at the end
    last = clouds[-1][2]
    fields = {f.name: (f.offset, f.type) for f in last.fields}
    assert set(fields) == {"x", "y", "z", "red", "green", "blue", "alpha"} and last.point_stride == 16
    rows = np.frombuffer(last.data, dtype=np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)]))
    model = load_ply(out / "model.ply")
    assert len(rows) == model.num_gaussians
    assert np.allclose(np.sort(rows["xyz"][:, 2]), np.sort(model.means[:, 2].detach().numpy()), atol=1e-6)
    assert attachments["model.ply"].data == (out / "model.ply").read_bytes()
    rounds = decoded["/selection/scene"]
    assert len(rounds) == cfg.supervisor.views_to_add
    for (_, _, upd), (_, _, sel) in zip(rounds, decoded["/selection"], strict=True):
        ids = [e.id for e in upd.entities]
        assert len(ids) == len(sel["candidates"]) and sum(i.endswith("/chosen") for i in ids) == 1
        chosen = next(e for e in upd.entities if e.id.endswith("/chosen"))
        assert chosen.texts and chosen.texts[0].text.startswith("chosen")
        assert upd.deletions  # a round replaces the previous one's frusta
    assert len(decoded["/views/scene"][-1][2].entities) == cfg.supervisor.initial_views + cfg.supervisor.views_to_add


def test_log_time_is_wall_clock_and_metadata_describes_the_session(run):
    cfg, out, _, summary, decoded, _, metadata, (t0, t1) = run
    assert t0 <= summary.statistics.message_start_time <= summary.statistics.message_end_time <= t1
    session = metadata["session"]
    for key in ("nbs_edge_version", "git_commit", "host", "start_time", "scene", "config"):
        assert session.get(key), key
    assert session["scene"] == cfg.scene.name and "[supervisor]" in session["config"]
    assert 'password = "**********"' in session["config"]
    for path in out.rglob("*"):
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), path
    logs = [m for _, _, m in decoded["/log"]]
    assert logs and any("view_added" in m.message for m in logs)


def test_the_layout_opens_the_recorded_topics(run):
    _, _, _, summary, _, _, _, _ = run
    layout = json.loads(LAYOUT.read_text())
    topics = {ch.topic for ch in summary.channels.values()}
    kinds = {key.split("!")[0] for key in layout["configById"]}
    assert {"3D", "Image", "Plot", "RosOut"} <= kinds
    named = set()
    for panel in layout["configById"].values():
        named |= set(panel.get("topics", {}))
        named |= {p["value"].split(".")[0] for p in panel.get("paths", [])}
        named |= {v for k, v in panel.get("imageMode", {}).items() if k.endswith("Topic")}
        named |= {lay["topic"] for lay in panel.get("layers", {}).values() if "topic" in lay}
        if "topicPath" in panel:
            named.add(panel["topicPath"])
    assert named and named <= topics, named - topics
    panels_in_layout = set(json.dumps(layout["layout"]).replace('"', " ").split())
    assert set(layout["configById"]) <= panels_in_layout
