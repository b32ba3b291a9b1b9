"""Recorded inputs: image folders (every PNG/JPEG, unreadable ones named) and MCAP frame/arm-pose pairing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nbs_edge.calibration.sources import image_folder, mcap_pose_pairs
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import ArmMode, ArmState, Provenance, RgbdFrame
from nbs_edge.recording import SessionWriter


def test_image_folder_reads_every_png_and_jpeg_in_name_order(tmp_path):
    img = np.zeros((8, 10, 3), np.uint8)
    img[..., 2] = 200  # red in RGB
    cv2.imwrite(str(tmp_path / "b.PNG"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "a.jpeg"), img)
    (tmp_path / "c.jpg").write_bytes(b"junk")
    (tmp_path / "notes.txt").write_text("x")
    got = image_folder(tmp_path)
    assert [n for n, _ in got.images] == ["a.jpeg", "b.PNG"] and [s.name for s in got.unreadable] == ["c.jpg"]
    assert got.images[1][1][0, 0].tolist() == [0, 0, 200]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no PNG or JPEG"):
        image_folder(empty)


def _frame(seq: int, t_ns: int) -> RgbdFrame:
    cam = PinholeCamera.from_fov(16, 12, 60.0)
    return RgbdFrame(np.zeros((12, 16, 3), np.uint8), np.zeros((12, 16), np.float32), cam,
                     Provenance("camera0", seq, t_ns))


def _state(seq: int, t_ns: int, x: float, mode: ArmMode) -> ArmState:
    T = np.eye(4)
    T[0, 3] = x
    return ArmState(np.zeros(7), T, mode, Provenance("arm0", seq, t_ns))


def test_frames_pair_with_the_last_idle_arm_state_before_them(tmp_path):
    s = 1_000_000_000
    rec = tmp_path / "r.mcap"
    with SessionWriter(rec) as w:
        w.write_rgbd(_frame(0, 1 * s))  # before any arm state
        w.write_arm_state(_state(0, 2 * s, 0.1, ArmMode.IDLE))
        w.write_rgbd(_frame(1, 2 * s + s // 2))  # pairs with x = 0.1
        w.write_arm_state(_state(1, 3 * s, 0.2, ArmMode.MOVING))
        w.write_rgbd(_frame(2, 3 * s + s // 10))  # the arm was moving
        w.write_arm_state(_state(2, 4 * s, 0.3, ArmMode.IDLE))
        w.write_rgbd(_frame(3, 10 * s))  # 6 s after the last state
    pairs, skipped = mcap_pose_pairs(rec, "camera0", "arm0")
    assert [(p.name, p.T_base_tcp[0, 3]) for p in pairs] == [("frame-0001", 0.1)]
    reasons = {k.name: k.reason for k in skipped}
    assert set(reasons) == {"frame-0000", "frame-0002", "frame-0003"}
    assert "moving" in reasons["frame-0002"] and "within 5.0 s" in reasons["frame-0003"]
