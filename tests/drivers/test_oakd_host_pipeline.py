"""depthai's own Sync node on a host-only pipeline pairs our frames; convert_group gives our units."""

from __future__ import annotations

import numpy as np
import pytest
from driver_test_utils import oakd_calibration_json, write_json

dai = pytest.importorskip("depthai", reason="depthai (the [oakd] extra) is not installed")

from nbs_edge.config import CameraConfig  # noqa: E402
from nbs_edge.drivers.oakd_calibration import load_calibration  # noqa: E402
from nbs_edge.drivers.oakd_host import HostSyncSession, make_color_frame, make_depth_frame  # noqa: E402
from nbs_edge.drivers.oakd_pipeline import color_to_rgb, convert_group, depth_to_metres, plan_pipeline  # noqa: E402
from nbs_edge.errors import DataError, ProtocolError  # noqa: E402


@pytest.fixture
def plan():
    return plan_pipeline(CameraConfig(type="oakd", width=64, height=48, fps=30.0))


@pytest.fixture
def session(plan, tmp_path):
    s = HostSyncSession(plan, load_calibration(write_json(tmp_path / "c.json", oakd_calibration_json())))
    yield s
    s.close()


def test_pairs_are_synchronised_and_converted(plan, session):
    rng = np.random.default_rng(3)
    sent = []
    for i in range(3):
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        depth = rng.uniform(0.2, 3.0, (48, 64)).astype(np.float32)
        depth[:5] = 0.0
        t = session.send(rgb, depth, t_device_ns=1_000_000_000 + i * 33_333_000, depth_lag_ns=2_000_000)
        sent.append((rgb, depth, t))
    for rgb, depth, t in sent:
        pair = convert_group(session.get(2.0), plan)
        assert np.array_equal(pair.color, rgb)
        assert pair.depth.dtype == np.float32
        mm = pair.depth.astype(np.float64) * 1000  # millimetre wire resolution
        assert np.allclose(mm, np.round(mm), atol=1e-3)
        assert np.max(np.abs(pair.depth - depth)) <= 0.0005 + 1e-6
        assert np.all(pair.depth[:5] == 0.0)
        assert pair.t_device_ns == t and pair.skew_ns == 2_000_000


def test_wrong_size_is_a_data_error(plan, session):
    session.send(np.zeros((40, 64, 3), np.uint8), np.ones((40, 64), np.float32))
    with pytest.raises(DataError, match="colour is 64x40, configured 64x48"):
        convert_group(session.get(2.0), plan)
    session.send(np.zeros((48, 64, 3), np.uint8), np.ones((24, 32), np.float32))
    with pytest.raises(DataError, match="depth is 32x24"):
        convert_group(session.get(2.0), plan)


def test_not_a_group_is_a_protocol_error(plan):
    with pytest.raises(ProtocolError, match="MessageGroup"):
        convert_group(make_color_frame(np.zeros((48, 64, 3), np.uint8), 0, 0), plan)


def test_colour_types_convert_to_rgb():
    rgb = np.random.default_rng(4).integers(0, 256, (8, 10, 3), dtype=np.uint8)
    f = dai.ImgFrame()
    f.setCvFrame(np.ascontiguousarray(rgb[..., ::-1]), dai.ImgFrame.Type.BGR888i)
    assert np.array_equal(color_to_rgb(f), rgb)
    g = dai.ImgFrame()
    g.setFrame(rgb)
    g.setType(dai.ImgFrame.Type.RGB888i)
    g.setWidth(10)
    g.setHeight(8)
    assert np.array_equal(color_to_rgb(g), rgb)


def test_depth_rejects_non_raw16():
    f = make_depth_frame(np.ones((4, 4)), 0, 0)
    assert np.allclose(depth_to_metres(f), 1.0)
    bad = dai.ImgFrame()
    bad.setCvFrame(np.zeros((4, 4, 3), np.uint8), dai.ImgFrame.Type.BGR888i)
    with pytest.raises(DataError, match="uint16"):
        depth_to_metres(bad)
