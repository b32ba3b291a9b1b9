"""OAK-D pipeline plan from config: pure validation, no depthai needed."""

from __future__ import annotations

import pytest

from nbs_edge.config import CameraConfig
from nbs_edge.drivers.oakd_pipeline import plan_pipeline, timedelta_ns
from nbs_edge.errors import ConfigError


def test_defaults_and_options():
    plan = plan_pipeline(CameraConfig(type="oakd", width=640, height=360, fps=15.0,
                                      options={"stereo_preset": "ROBOTICS", "sync_threshold_ms": 20}))
    assert (plan.width, plan.height, plan.fps) == (640, 360, 15.0)
    assert plan.options.stereo_preset == "ROBOTICS" and plan.options.color_socket == "CAM_A"
    assert timedelta_ns(plan.sync_threshold) == 20_000_000


@pytest.mark.parametrize("cam, match", [
    (dict(width=650, height=360), "camera.width: 650 must be a multiple of 16"),
    (dict(width=640, height=360, fps=90.0), "camera.fps"),
    (dict(width=640, height=360, options={"stereo_preset": "MAGIC"}), "camera.options.stereo_preset"),
    (dict(width=640, height=360, options={"sync_treshold_ms": 5}), "camera.options.sync_treshold_ms"),
    (dict(width=640, height=360, options={"sync_threshold_ms": 40}), "half a frame period"),
    (dict(width=640, height=360, options={"left_socket": "CAM_A"}), "must differ"),
    (dict(width=640, height=360, options={"reconnect_initial_s": 5, "reconnect_max_s": 1}), "reconnect_max_s"),
])
def test_bad_config_names_the_key(cam, match):
    with pytest.raises(ConfigError, match=match):
        plan_pipeline(CameraConfig(type="oakd", **cam))


def test_timedelta_ns_is_exact():
    import datetime

    td = datetime.timedelta(days=2, seconds=7, microseconds=123457)
    assert timedelta_ns(td) == ((2 * 86400 + 7) * 10**6 + 123457) * 1000
