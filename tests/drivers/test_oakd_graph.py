"""build_pipeline wiring, checked against depthai's real node classes (no device needed).

A recording pipeline hands out nodes that only accept methods the real depthai node class has,
so an SDK rename fails here; the recorded calls show the graph: colour output at the configured
size and fps, stereo depth aligned to the colour socket at the same size, both into one Sync.
"""

from __future__ import annotations

from typing import Any

import pytest

dai = pytest.importorskip("depthai", reason="depthai (the [oakd] extra) is not installed")

from nbs_edge.config import CameraConfig  # noqa: E402
from nbs_edge.drivers.oakd_pipeline import build_pipeline, plan_pipeline  # noqa: E402


class Port:
    def __init__(self, owner: RecordingNode, name: str) -> None:
        self.owner, self.name, self.links = owner, name, []

    def link(self, other: Port) -> None:
        self.links.append(other)

    def createOutputQueue(self, maxSize: int, blocking: bool) -> tuple:  # noqa: N802 - depthai's name
        return ("queue", self, maxSize, blocking)


class Inputs(dict):
    def __init__(self, owner: RecordingNode) -> None:
        super().__init__()
        self.owner = owner

    def __missing__(self, key: str) -> Port:
        self[key] = Port(self.owner, f"inputs[{key}]")
        return self[key]


class RecordingNode:
    def __init__(self, real_cls: type) -> None:
        self.real_cls = real_cls
        self.calls: list[tuple[str, tuple, dict]] = []
        self.inputs = Inputs(self)
        self.out = Port(self, "out")
        self.depth = Port(self, "depth")
        self.outputs: list[Port] = []

    def __getattr__(self, name: str) -> Any:
        if not hasattr(self.real_cls, name):
            raise AttributeError(f"depthai {self.real_cls.__name__} has no method {name}")

        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls.append((name, args, kwargs))
            if name == "build":
                return self
            if name == "requestOutput":
                port = Port(self, f"output{len(self.outputs)}")
                self.outputs.append(port)
                return port
            return None

        return call

    def called(self, name: str) -> list[tuple[tuple, dict]]:
        return [(a, k) for n, a, k in self.calls if n == name]


class RecordingPipeline:
    def __init__(self) -> None:
        self.nodes: list[RecordingNode] = []

    def create(self, cls: type) -> RecordingNode:
        node = RecordingNode(cls)
        self.nodes.append(node)
        return node

    def of(self, cls: type) -> list[RecordingNode]:
        return [n for n in self.nodes if n.real_cls is cls]


def test_graph_matches_the_plan():
    plan = plan_pipeline(CameraConfig(type="oakd", width=640, height=352, fps=15.0,
                                      options={"stereo_preset": "ROBOTICS", "subpixel": True, "queue_size": 3}))
    pipe = RecordingPipeline()
    queue = build_pipeline(pipe, plan)

    color, left, right = pipe.of(dai.node.Camera)
    (stereo,) = pipe.of(dai.node.StereoDepth)
    (sync,) = pipe.of(dai.node.Sync)
    assert color.called("build")[0][0] == (dai.CameraBoardSocket.CAM_A,)
    assert left.called("build")[0][0] == (dai.CameraBoardSocket.CAM_B,)
    assert right.called("build")[0][0] == (dai.CameraBoardSocket.CAM_C,)
    args, kw = color.called("requestOutput")[0]
    assert args == ((640, 352),) and kw["fps"] == 15.0 and kw["type"] == dai.ImgFrame.Type.RGB888i
    assert kw["enableUndistortion"] is True
    sargs, skw = stereo.called("build")[0]
    assert sargs == (left.outputs[0], right.outputs[0])
    assert skw["presetMode"] == dai.node.StereoDepth.PresetMode.ROBOTICS
    assert stereo.called("setDepthAlign")[0][0] == (dai.CameraBoardSocket.CAM_A,)
    assert stereo.called("setOutputSize")[0][0] == (640, 352)
    assert stereo.called("setSubpixel")[0][0] == (True,)
    assert color.outputs[0].links == [sync.inputs["rgb"]]
    assert stereo.depth.links == [sync.inputs["depth"]]
    assert sync.called("setRunOnHost")[0][0] == (False,)
    threshold = sync.called("setSyncThreshold")[0][0][0]
    assert threshold.total_seconds() == pytest.approx(0.010)
    assert queue == ("queue", sync.out, 3, False)


def test_recording_node_rejects_methods_depthai_lacks():
    node = RecordingNode(dai.node.StereoDepth)
    with pytest.raises(AttributeError, match="no method setDepthAlignment"):
        node.setDepthAlignment(1)
