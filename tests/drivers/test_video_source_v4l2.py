"""V4L2 negotiation of OpenCvFrameSource: MJPG, size, fps, manual exposure; a camera that disagrees fails typed."""

from __future__ import annotations

import cv2
import pytest

from nbs_edge.drivers.video_source import CaptureSettings, OpenCvFrameSource
from nbs_edge.errors import DeviceInitError


class FakeV4l2Capture:
    """Stands in for cv2.VideoCapture on a V4L2 device: records set(), reports what the 'camera' accepted."""

    def __init__(self, accepts: dict[int, float], refuse_exposure: bool = False) -> None:
        self.sets: list[tuple[int, float]] = []
        self.props = dict(accepts)
        self.refuse_exposure = refuse_exposure
        self.released = False

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, value))
        return not (prop == cv2.CAP_PROP_EXPOSURE and self.refuse_exposure)

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def release(self) -> None:
        self.released = True


MJPG = float(cv2.VideoWriter_fourcc(*"MJPG"))
YUYV = float(cv2.VideoWriter_fourcc(*"YUYV"))
SETTINGS = CaptureSettings(1024, 768, 30.0, "MJPG", exposure=156)


def source() -> OpenCvFrameSource:
    return OpenCvFrameSource("/dev/v4l/by-id/usb-DenseTact-video-index0", SETTINGS)


def test_requests_mjpg_size_fps_and_manual_exposure():
    cap = FakeV4l2Capture({cv2.CAP_PROP_FRAME_WIDTH: 1024, cv2.CAP_PROP_FRAME_HEIGHT: 768,
                           cv2.CAP_PROP_FOURCC: MJPG})
    source()._configure_v4l2(cap, SETTINGS)
    sets = dict(cap.sets)
    assert sets[cv2.CAP_PROP_FOURCC] == MJPG
    assert (sets[cv2.CAP_PROP_FRAME_WIDTH], sets[cv2.CAP_PROP_FRAME_HEIGHT], sets[cv2.CAP_PROP_FPS]) == (1024, 768, 30)
    assert sets[cv2.CAP_PROP_AUTO_EXPOSURE] == 1 and sets[cv2.CAP_PROP_EXPOSURE] == 156
    order = [p for p, _ in cap.sets]
    assert order.index(cv2.CAP_PROP_FOURCC) < order.index(cv2.CAP_PROP_FRAME_WIDTH)  # format before size
    assert order.index(cv2.CAP_PROP_AUTO_EXPOSURE) < order.index(cv2.CAP_PROP_EXPOSURE)
    assert not cap.released


@pytest.mark.parametrize("props, match", [
    ({cv2.CAP_PROP_FRAME_WIDTH: 640, cv2.CAP_PROP_FRAME_HEIGHT: 480, cv2.CAP_PROP_FOURCC: MJPG}, "640x480"),
    ({cv2.CAP_PROP_FRAME_WIDTH: 1024, cv2.CAP_PROP_FRAME_HEIGHT: 768, cv2.CAP_PROP_FOURCC: YUYV}, "YUYV"),
])
def test_a_camera_that_negotiates_otherwise_is_refused(props, match):
    cap = FakeV4l2Capture(props)
    with pytest.raises(DeviceInitError, match=rf"usb-DenseTact.*asked for MJPG 1024x768.*{match}"):
        source()._configure_v4l2(cap, SETTINGS)
    assert cap.released


def test_refused_exposure_is_reported():
    cap = FakeV4l2Capture({}, refuse_exposure=True)
    with pytest.raises(DeviceInitError, match="refused exposure 156"):
        source()._configure_v4l2(cap, SETTINGS)
