"""PLY export/import: the standard 3DGS header, channel-major f_rest, exact round trip, bad files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from splat_train_utils import one_torch_thread, random_gaussians  # noqa: F401 (autouse fixture)

from nbs_edge.errors import DataError
from nbs_edge.splat.ply import load_ply, save_ply

# the vertex properties of a degree-3 PLY as written by the original 3DGS (INRIA) save_ply
REFERENCE_3DGS = (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
                  + [f"f_rest_{i}" for i in range(45)] + ["opacity"] + [f"scale_{i}" for i in range(3)]
                  + [f"rot_{i}" for i in range(4)])


def _header(path):
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    return raw[:end].decode("ascii").splitlines(), raw[end:]


def _model(n=37, degree=3, seed=0):
    m = random_gaussians(n, seed, sh_degree=degree)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        m.params["shN"].copy_(torch.randn(m.params["shN"].shape, generator=g))
        m.params["opacities"].copy_(torch.randn(n, generator=g))
    return m


def test_header_is_the_3dgs_layout_plus_extras(tmp_path):
    m = _model()
    path = save_ply(m, tmp_path / "m.ply")
    lines, body = _header(path)
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", f"element vertex {m.num_gaussians}"]
    props = [ln.split() for ln in lines[3:-1]]
    assert all(p[:2] == ["property", "float"] for p in props)
    names = [p[2] for p in props]
    assert names == REFERENCE_3DGS + ["extra_0"]
    assert len(body) == m.num_gaussians * len(names) * 4


def test_body_values_and_channel_major_rest(tmp_path):
    m = _model(n=5)
    path = save_ply(m, tmp_path / "m.ply")
    lines, body = _header(path)
    names = [ln.split()[2] for ln in lines[3:-1]]
    rows = np.frombuffer(body, dtype="<f4").reshape(5, len(names))
    col = {n: rows[:, i] for i, n in enumerate(names)}
    p = {k: v.detach().numpy() for k, v in m.params.items()}
    np.testing.assert_array_equal(col["x"], p["means"][:, 0])
    np.testing.assert_array_equal(col["f_dc_2"], p["sh0"][:, 0, 2])
    # 3DGS: f_rest_{c * 15 + k} is band coefficient k of channel c
    for c in range(3):
        for k in range(15):
            np.testing.assert_array_equal(col[f"f_rest_{c * 15 + k}"], p["shN"][:, k, c])
    np.testing.assert_array_equal(col["opacity"], p["opacities"])
    np.testing.assert_array_equal(col["scale_1"], p["scales"][:, 1])
    np.testing.assert_array_equal(col["rot_0"], p["quats"][:, 0])  # w first
    np.testing.assert_array_equal(col["nx"], 0)


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_round_trip_is_exact(tmp_path, degree):
    m = _model(degree=degree, seed=degree)
    back = load_ply(save_ply(m, tmp_path / "m.ply"))
    assert back.sh_degree == degree and back.num_extras == 1
    for k in m.params:
        assert torch.equal(back.params[k], m.params[k]), k


def test_empty_model_round_trip(tmp_path):
    m = _model(n=0)
    back = load_ply(save_ply(m, tmp_path / "e.ply"))
    assert back.num_gaussians == 0


def test_bad_files_raise_data_error(tmp_path):
    path = save_ply(_model(n=4), tmp_path / "m.ply")
    raw = path.read_bytes()
    (tmp_path / "trunc.ply").write_bytes(raw[:-10])
    (tmp_path / "ascii.ply").write_bytes(raw.replace(b"binary_little_endian", b"ascii", 1))
    (tmp_path / "junk.ply").write_bytes(b"hello")
    for name in ("trunc.ply", "ascii.ply", "junk.ply", "missing.ply"):
        with pytest.raises(DataError):
            load_ply(tmp_path / name)


def test_lower_degree_export_keeps_the_trained_bands_and_a_frame_comment(tmp_path):
    m = _model(degree=3)
    path = save_ply(m, tmp_path / "d1.ply", sh_degree=1, comments=["frame: robot base, z up, metres"])
    lines, body = _header(path)
    assert lines[2] == "comment frame: robot base, z up, metres"
    assert sum(ln.startswith("property float f_rest_") for ln in lines) == 9  # 3 colours x 3 degree-1 bands
    back = load_ply(path)
    assert back.sh_degree == 1
    assert torch.equal(back.params["shN"], m.params["shN"][:, :3])  # the first three bands, channel order kept
    for name in ("means", "sh0", "opacities", "scales", "quats", "extras"):
        assert torch.equal(back.params[name], m.params[name]), name
    with pytest.raises(DataError, match="SH degree 4"):
        save_ply(m, tmp_path / "bad.ply", sh_degree=4)
    with pytest.raises(DataError, match="one line"):
        save_ply(m, tmp_path / "bad.ply", comments=["two\nlines"])
