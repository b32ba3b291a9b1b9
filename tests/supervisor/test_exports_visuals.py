"""Exports other tools read (cameras.json in the INRIA layout, the PLY's degree and frame comment) and the
arrays the viewers draw (covariances, colours, the URDF's display geometry), against independent math."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.planning.kinematics import gen3_urdf
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.ply import load_ply
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor import exports, visuals


def _model(n=40, degree=2, seed=0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    quats = torch.randn(n, 4, generator=g)
    m = Gaussians.create(torch.randn(n, 3, generator=g), torch.rand(n, 3, generator=g) * 0.05 + 0.01, quats,
                         torch.rand(n, generator=g) * 0.9 + 0.05, torch.rand(n, 3, generator=g), sh_degree=degree)
    with torch.no_grad():
        m.params["shN"].copy_(torch.randn(m.params["shN"].shape, generator=g))
    return m


def test_cameras_json_is_the_inria_layout(tmp_path):
    cam = PinholeCamera(64, 48, 55.0, 57.0, 32.0, 24.0)
    T = look_at([0.8, 0.3, 0.5], [0.5, 0.0, 0.1])
    view = TrainingView(torch.rand(48, 64, 3), cam, T, name="init-000")
    path = exports.write_cameras([view], [T], tmp_path)
    (entry,) = json.loads(path.read_text())
    assert entry["img_name"] == "init-000" and (entry["width"], entry["height"]) == (64, 48)
    assert (entry["fx"], entry["fy"]) == (55.0, 57.0)
    # INRIA camera_to_JSON: position = camera centre, rotation = camera-to-world; so W2C = inverse of [R | p]
    R, p = np.array(entry["rotation"]), np.array(entry["position"])
    W2C = np.eye(4)
    W2C[:3, :3], W2C[:3, 3] = R.T, -R.T @ p
    target = np.array([0.5, 0.0, 0.1, 1.0])
    x = (W2C @ target)[:3]
    u, v = cam.fx * x[0] / x[2] + cam.cx, cam.fy * x[1] / x[2] + cam.cy
    assert np.allclose([u, v], [32.0, 24.0], atol=1e-9)  # look_at's target projects to the image centre
    assert (tmp_path / "images" / "init-000.png").is_file()
    assert np.allclose(exports.entry_pose(exports.read_cameras(path)[0]), T)


def test_the_ply_carries_the_trained_degree_and_its_frame(tmp_path):
    m = _model(degree=3)
    path = exports.write_model(m, tmp_path / "model.ply", sh_degree=1)
    header = path.read_bytes().split(b"end_header")[0].decode()
    assert "comment frame: robot base" in header and "z up, metres" in header and "comment sh_degree: 1" in header
    assert load_ply(path).sh_degree == 1


def test_splat_arrays_covariance_and_colour():
    m = _model()
    arrays = visuals.splat_arrays(m)
    q = m.quats.detach().numpy()  # w x y z
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    S = np.stack([np.diag(s) for s in m.scales.detach().numpy()])
    want = R @ S @ S @ np.transpose(R, (0, 2, 1))
    assert np.allclose(arrays.covariances, want, rtol=1e-5, atol=1e-9)
    C0 = 0.28209479177387814  # SH band 0
    rgb = np.clip(m.params["sh0"].detach().numpy()[:, 0] * C0 + 0.5, 0, 1)
    assert np.allclose(arrays.rgbs, rgb, atol=1e-6)
    assert np.allclose(arrays.opacities[:, 0], m.opacities.detach().numpy())
    pts, rgba = visuals.splat_points(m, max_points=10)
    keep = np.argsort(-m.opacities.detach().numpy())[:10]
    assert np.allclose(np.sort(pts[:, 0]), np.sort(m.means.detach().numpy()[keep, 0]))  # the 10 most opaque
    assert rgba.dtype == np.uint8 and rgba.shape == (10, 4)


def test_display_urdf_draws_each_segment_from_its_link_to_the_next_joint():
    urdf = visuals.display_urdf(gen3_urdf())
    root = ET.fromstring(urdf)
    links = {link.get("name"): link for link in root.iter("link")}
    n = 0
    for j in ET.fromstring(gen3_urdf()).iter("joint"):
        xyz = np.array([float(v) for v in j.find("origin").get("xyz").split()])
        vis = links[j.find("parent").get("link")].find("visual")
        o = vis.find("origin")
        centre = np.array([float(v) for v in o.get("xyz").split()])
        rpy = [float(v) for v in o.get("rpy").split()]
        length = float(vis.find("geometry/cylinder").get("length"))
        axis = Rotation.from_euler("xyz", rpy).as_matrix() @ np.array([0.0, 0, 1])  # URDF rpy: fixed x, y, z
        assert np.isclose(length, np.linalg.norm(xyz), atol=1e-6)
        assert np.allclose(centre, xyz / 2, atol=1e-6)
        assert np.allclose(axis * length, xyz, atol=1e-5)  # the cylinder runs along the segment
        n += 1
    assert n == 8
    # the kinematics are untouched: the same joints, origins and axes as the planning URDF
    assert [ET.tostring(j) for j in root.iter("joint")] == [ET.tostring(j) for j in ET.fromstring(gen3_urdf()).iter("joint")]


def test_turntable_ring_sits_on_the_views_and_the_gif_loops(tmp_path):
    from PIL import Image

    from nbs_edge.supervisor import turntable

    center = np.array([0.5, 0.0, 0.1])
    cam = PinholeCamera(64, 48, 55.0, 55.0, 32.0, 24.0)
    eyes = [center + 0.4 * np.array([np.cos(a) * np.cos(0.5), np.sin(a) * np.cos(0.5), np.sin(0.5)])
            for a in (0.3, 1.9, 4.0)]
    views = [TrainingView(torch.zeros(48, 64, 3), cam, look_at(e, center), name=f"h{i}") for i, e in enumerate(eyes)]
    poses = turntable.turntable_poses(center, views, frames=12)
    rel = np.array([T[:3, 3] - center for T in poses])
    assert np.allclose(np.linalg.norm(rel, axis=1), 0.4) and np.allclose(rel[:, 2], 0.4 * np.sin(0.5))
    assert np.allclose(poses[0][:3, 3], eyes[0])  # starts at the first view
    for T in poses:  # every frame looks at the object
        assert np.allclose(np.cross(T[:3, 2], center - T[:3, 3]), 0, atol=1e-9)
    path = turntable.write_turntable(_model(n=200, degree=0), poses, cam, 0, "auto", tmp_path / "t.gif")
    gif = Image.open(path)
    assert gif.n_frames == 12 and gif.size[0] == turntable.MIN_WIDTH and gif.info.get("loop") == 0
