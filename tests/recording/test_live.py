"""The live sink: a real WebSocket client gets what the session writer records (same topics, schemas and
bytes), a late client gets the state messages, a client that never reads costs nothing, bad input is
a clear error."""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import threading
import time

import numpy as np
import pytest
import websockets
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log

from bench.live_client import SUBPROTOCOLS, BackgroundClient, collect
from nbs_edge.errors import ConfigError, MissingExtraError
from nbs_edge.geometry import look_at
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance
from nbs_edge.recording import SessionReader, SessionWriter
from nbs_edge.recording.live import LiveSink
from nbs_edge.recording.scene import decode_point_cloud, encode_point_cloud
from tests.recording.session_builder import make_frame

pytest.importorskip("foxglove")


def _url(sink: LiveSink) -> str:
    return f"ws://127.0.0.1:{sink.port}"


def test_a_client_gets_the_recorded_topics_and_messages(tmp_path):
    rng = np.random.default_rng(0)
    frames = [make_frame(rng, i, look_at([1, 0.2 * i, 1], [0, 0, 0]), 1000 + i) for i in range(4)]
    with LiveSink(port=0) as sink, SessionWriter(tmp_path / "s.mcap", live=sink) as w:
        assert sink.host == "127.0.0.1"
        w.write_rgbd(frames.pop(0))  # advertises the topics; nobody listens yet, so this one is not seen
        w.write_log("before anyone listens")
        assert sink.drain()
        client = BackgroundClient(_url(sink), 4.0)
        time.sleep(1.0)  # the client connects and subscribes
        for f in frames:
            w.write_rgbd(f)
            w.write_log(f"frame {f.provenance.seq}", "warning")
        got = client.join()
    assert {"/camera/camera0/color", "/camera/camera0/depth", "/camera/camera0/pose", "/log"} <= got.topics()
    ads = {c["topic"]: c for c in got.channels.values()}
    assert ads["/camera/camera0/color"]["schemaName"] == "foxglove.CompressedImage"
    assert ads["/camera/camera0/color"]["encoding"] == "protobuf"
    colors = [CompressedImage.FromString(d) for _, d in got.messages["/camera/camera0/color"]]
    assert len(colors) == 3 and all(c.format == "png" and c.frame_id == "camera0" for c in colors)
    logs = [Log.FromString(d) for _, d in got.messages["/log"]]
    assert [m.message for m in logs] == ["frame 1", "frame 2", "frame 3"]
    assert all(m.level == Log.WARNING for m in logs)
    # the same bytes and the same (wall-clock) log times as the file
    with SessionReader(tmp_path / "s.mcap") as r:
        recorded = [(m.file_log_time_ns, m.data) for m in r.messages(["/camera/camera0/color"])][1:]
    assert got.messages["/camera/camera0/color"] == recorded
    assert sink.dropped == 0 and sink.sent == sink.published


def test_a_late_client_gets_the_tf_tree_and_the_latest_splat(tmp_path):
    pts = np.random.default_rng(1).normal(size=(50, 3)).astype(np.float32)
    rgba = np.full((50, 4), 200, np.uint8)
    with LiveSink(port=0) as sink, SessionWriter(tmp_path / "s.mcap", live=sink) as w:
        w.arm_tree = lambda s: [("base", "base_link", np.eye(4)), ("base_link", "arm0/tcp", s.T_base_tcp)]
        for i in range(3):
            T = look_at([0.5, 0.1 * i, 0.5], [0, 0, 0])
            w.write_arm_state(ArmState(np.zeros(7), T, ArmMode.IDLE, Provenance("arm0", i, 100 + i)))
            w.write_message("/splat", "foxglove.PointCloud", encode_point_cloud(pts * (i + 1), rgba, "base", 200 + i))
        assert sink.drain()
        got = asyncio.run(collect(_url(sink), 2.0, {"/tf", "/splat"}))
    children = {FrameTransform.FromString(d).child_frame_id for _, d in got.messages["/tf"]}
    assert children == {"base_link", "arm0/tcp"}
    (_, cloud), = got.messages["/splat"]  # only the latest is kept
    assert np.allclose(decode_point_cloud(cloud)[0], pts * 3)


def test_a_client_that_never_reads_does_not_slow_the_writer(tmp_path):
    """The stalled client's TCP window fills; the SDK drops its oldest messages; publish() never waits and
    a reading client still gets the newest data."""
    big = np.random.default_rng(2).integers(0, 255, (300, 400, 3), dtype=np.uint8)  # ~360 KB of PNG each
    with LiveSink(port=0, client_backlog=8) as sink, SessionWriter(tmp_path / "s.mcap", live=sink) as w:
        w.write_image("/camera/camera0/raw", big, 1)
        stop = threading.Event()

        async def stalled() -> None:  # subscribes to everything, then never reads again
            async with websockets.connect(_url(sink), subprotocols=SUBPROTOCOLS, max_size=None, max_queue=1) as ws:
                for _ in range(5):
                    body = json.loads(await ws.recv())
                    if body.get("op") == "advertise":
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": c["id"], "channelId": c["id"]} for c in body["channels"]]}))
                        break
                while not stop.is_set():
                    await asyncio.sleep(0.05)

        t = threading.Thread(target=lambda: asyncio.run(stalled()), daemon=True)
        t.start()
        reader = BackgroundClient(_url(sink), 12.0, {"/camera/camera0/raw"})
        time.sleep(1.5)
        assert sink.subscriptions >= 2  # both clients are subscribed
        worst = 0.0
        for i in range(150):  # ~50 MB for the stalled client
            t0 = time.perf_counter()
            sink.publish("/camera/camera0/raw", big.tobytes()[: 350_000 + i], 10 + i)
            worst = max(worst, time.perf_counter() - t0)
        assert worst < 0.05, f"publish blocked {worst:.3f} s"
        assert sink.drain(20.0), "the sender thread is stuck behind the stalled client"
        w.write_log("still alive")
        got = reader.join()
        stop.set()
        t.join(5)
    assert sink.sent + sink.dropped == sink.published
    times = [t for t, _ in got.messages["/camera/camera0/raw"]]
    assert times and times[-1] == 10 + 149  # the reading client got the newest message
    with SessionReader(tmp_path / "s.mcap") as r:
        assert r.count("/log") == 1  # the recording is whole whatever the viewers do


def test_the_queue_drops_the_oldest_when_the_sender_falls_behind():
    with LiveSink(port=0, queue_messages=4) as sink:
        sink.advertise("/x", "nbs.X", "jsonschema", "json", b"{}")
        gate = threading.Lock()
        gate.acquire()
        original = sink._send
        sink._send = lambda *a: (gate.acquire(), gate.release(), original(*a))  # the sender blocks on the first
        for i in range(20):
            sink.publish("/x", json.dumps({"i": i}).encode(), i)
        time.sleep(0.2)
        assert sink.dropped >= 20 - 4 - 1 and sink.queued <= 4
        kept = [json.loads(d)["i"] for _, d, _ in list(sink._queue)]
        assert kept == sorted(kept) and kept[-1] == 19  # the newest survive
        gate.release()
        assert sink.drain()


def test_a_port_in_use_is_a_config_error_naming_it():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"127.0.0.1:{port}"):
            LiveSink(port=port)


def test_without_the_sdk_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'nbs-edge\[live\]'"):
        LiveSink(port=0)
