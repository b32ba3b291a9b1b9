"""A whole run with the live view on and a Foxglove client connected: the client sees the run as it
happens (camera, TF tree, splat, selection, metrics), the browser viewer gets the splat, the run is fine."""

from __future__ import annotations

import asyncio

import pytest
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from bench.live_client import BackgroundClient
from nbs_edge.config import LiveConfig
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.live_view import LiveView
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config

pytest.importorskip("foxglove")
pytest.importorskip("viser")


def test_a_connected_client_follows_the_run(tmp_path):
    cfg = tiny_config(recording={"splat_every": 30})
    with LiveView.start(LiveConfig(enabled=True, port=0, viewer_port=0)) as view:
        client = BackgroundClient(f"ws://127.0.0.1:{view.sink.port}", 120.0)
        sup = Supervisor(cfg, tmp_path / "s", progress=False, live=view)
        outcome = asyncio.run(sup.run())
        assert outcome.exit_code == 0, outcome.reason
        client_sink = view.sink
        assert view.viewer is not None and view.viewer.splat_updates >= 3 and view.viewer.shown_gaussians > 0
    got = client.join(150.0)
    for topic in ("/camera/camera0/color", "/tf", "/splat", "/selection/scene", "/metrics", "/log"):
        assert got.messages[topic], topic
    clouds = [PointCloud.FromString(d) for _, d in got.messages["/splat"]]
    assert len(clouds) >= 3 and all(c.frame_id == "base" and c.point_stride == 16 for c in clouds)
    with SessionReader(tmp_path / "s" / "session.mcap") as r:
        recorded = r.count("/splat")
    assert len(clouds) <= recorded and client_sink.dropped == 0
