"""Reading dataclasses reject wrong shapes/dtypes at construction, naming the field."""

from __future__ import annotations

import time

import numpy as np
import pytest

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal import ArmMode, ArmState, Provenance, RgbdFrame, TactileFrame

CAM = PinholeCamera(8, 6, 10, 10, 4, 3)


def prov() -> Provenance:
    return Provenance.now("dev0", 1)


def good(**kw):
    args = dict(color=np.zeros((6, 8, 3), np.uint8), depth=np.ones((6, 8), np.float32), intrinsics=CAM,
                provenance=prov())
    args.update(kw)
    return RgbdFrame(**args)


def test_valid_frame():
    f = good(T_base_camera=np.eye(4))
    assert f.provenance.age_s() < 1.0


@pytest.mark.parametrize("kw, field", [
    ({"color": np.zeros((6, 8, 3), np.float32)}, "RgbdFrame.color"),
    ({"color": np.zeros((6, 9, 3), np.uint8)}, "RgbdFrame.color"),
    ({"depth": np.ones((6, 8), np.float64)}, "RgbdFrame.depth"),
    ({"depth": np.full((6, 8), np.nan, np.float32)}, "RgbdFrame.depth"),
    ({"depth": -np.ones((6, 8), np.float32)}, "RgbdFrame.depth"),
    ({"T_base_camera": np.eye(3)}, "RgbdFrame.T_base_camera"),
    ({"T_base_camera": np.full((4, 4), np.inf)}, "RgbdFrame.T_base_camera"),
    ({"color": [[0]]}, "RgbdFrame.color"),
])
def test_bad_frames_name_the_field(kw, field):
    with pytest.raises(DataError, match=field.replace(".", r"\.")):
        good(**kw)


def test_tactile_and_arm_validation():
    TactileFrame(np.zeros((4, 4, 3), np.uint8), "cal-1", prov())
    with pytest.raises(DataError, match="TactileFrame.image"):
        TactileFrame(np.zeros((4, 4, 2), np.uint8), "cal-1", prov())
    with pytest.raises(DataError, match="TactileFrame.image"):
        TactileFrame(np.zeros((4, 4), np.float32), "cal-1", prov())
    s = ArmState(np.zeros(7), np.eye(4), ArmMode.IDLE, prov())
    assert not s.in_fault
    assert ArmState(np.zeros(7), np.eye(4), ArmMode.IDLE, prov(), faults=("overcurrent",)).in_fault
    with pytest.raises(DataError, match="ArmState.joint_positions"):
        ArmState(np.array([np.nan] * 7), np.eye(4), ArmMode.IDLE, prov())


def test_provenance_uses_monotonic_clock():
    t0 = time.monotonic_ns()
    p = Provenance.now("x", 3, t_device_ns=123)
    assert t0 <= p.t_host_ns <= time.monotonic_ns() and p.t_device_ns == 123
