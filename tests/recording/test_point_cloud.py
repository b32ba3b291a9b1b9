"""Point clouds (touch contact points): a foxglove.PointCloud that a generic protobuf reader decodes from the
schema in the file, and that our decoder reads back exactly (float32)."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from nbs_edge.errors import DataError
from nbs_edge.recording import SessionReader, SessionWriter, codec


def test_point_cloud_round_trip_and_foxglove_decoding(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(57, 3))
    nrm = rng.normal(size=(57, 3))
    path = tmp_path / "pc.mcap"
    with SessionWriter(path) as w:
        w.write_point_cloud("/tactile/tactile0/contact_points", pts, 1234, normals=nrm, seq=7)
        w.write_point_cloud("/plain", pts[:3], 1300)
    with SessionReader(path) as r:
        (m,) = list(r.messages(["/tactile/tactile0/contact_points"]))
        fields, frame = codec.decode_point_cloud(m.data)
        assert m.schema_name == "foxglove.PointCloud" and m.log_time_ns == 1234 and frame == "base"
        got = np.stack([fields[k] for k in ("x", "y", "z")], axis=1)
        np.testing.assert_array_equal(got, pts.astype(np.float32))
        np.testing.assert_array_equal(np.stack([fields[k] for k in ("nx", "ny", "nz")], 1), nrm.astype(np.float32))
        (plain,) = list(r.messages(["/plain"]))
        assert set(codec.decode_point_cloud(plain.data)[0]) == {"x", "y", "z"}
    with open(path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/tactile/tactile0/contact_points"]))
    _, _, msg, proto = decoded[0]
    assert proto.point_stride == 24 and [f.name for f in proto.fields] == ["x", "y", "z", "nx", "ny", "nz"]
    assert proto.frame_id == "base" and proto.pose.orientation.w == 1.0
    assert proto.timestamp.ToNanoseconds() == 1234 and len(proto.data) == 57 * 24


def test_bad_point_clouds_are_data_errors():
    with pytest.raises(DataError, match="finite"):
        codec.encode_point_cloud(np.full((2, 3), np.nan), "base", 0)
    with pytest.raises(DataError, match="N, 3"):
        codec.encode_point_cloud(np.zeros((2, 3)), "base", 0, normals=np.zeros((3, 3)))
    bad = codec.encode_point_cloud(np.zeros((2, 3)), "base", 0)[:-5]
    with pytest.raises(DataError):
        codec.decode_point_cloud(bad)
