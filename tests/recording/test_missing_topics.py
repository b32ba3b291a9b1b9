"""A recording missing what a consumer needs fails with the list of missing topics."""

from __future__ import annotations

import pytest

from nbs_edge.errors import MissingTopicsError
from nbs_edge.recording import SessionReader
from tests.recording.session_builder import build_session


def test_require_topics_lists_every_missing_one(tmp_path):
    s = build_session(tmp_path / "s.mcap", n_views=2, arm=False, tactile=False)
    with SessionReader(s.path) as r:
        r.require_topics(["/camera/camera0/color", "/camera/camera0/pose"])
        with pytest.raises(MissingTopicsError) as info:
            r.require_topics(["/camera/camera0/color", "/arm/arm0/joint_states", "/tactile/tactile0/image"])
        assert info.value.missing == ["/arm/arm0/joint_states", "/tactile/tactile0/image"]
        assert str(s.path) in str(info.value) and "/tactile/tactile0/image" in str(info.value)
        with pytest.raises(MissingTopicsError, match="/camera/camera9/color"):
            list(r.rgbd_frames("camera9"))
        with pytest.raises(MissingTopicsError, match="/arm/arm0/joint_states"):
            list(r.arm_states("arm0"))
