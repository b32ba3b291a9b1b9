"""Projection against independent formulas: OpenCV for the means, a finite-difference Jacobian of the
pinhole map for the 2D covariances, numpy eigenvalues for the radii, and the culling rules."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from nbs_edge.splat.project import EPS2D, camera_normals, project_gaussians, quat_to_rotmat


def _scene(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.3
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = 0.02 + 0.1 * torch.rand(n, 3, generator=g, dtype=torch.float64)
    return means, quats, scales


def test_means2d_match_cv2_project_points(camera_factory):
    cam = camera_factory(width=64, height=48, dtype=torch.float64)
    means, quats, scales = _scene()
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, cam.width, cam.height)
    R = cam.viewmat[:3, :3].numpy()
    rvec, _ = cv2.Rodrigues(R)
    expected, _ = cv2.projectPoints(means.numpy(), rvec, cam.viewmat[:3, 3].numpy(), cam.K.numpy(), None)
    np.testing.assert_allclose(proj.means2d.numpy(), expected.reshape(-1, 2), rtol=0, atol=1e-9)
    p_cam = means.numpy() @ R.T + cam.viewmat[:3, 3].numpy()
    np.testing.assert_allclose(proj.depths.numpy(), p_cam[:, 2], atol=1e-12)


def _pixel(point_world: np.ndarray, viewmat: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = viewmat[:3, :3] @ point_world + viewmat[:3, 3]
    return np.array([K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]])


def test_cov2d_matches_finite_difference_jacobian(camera_factory):
    cam = camera_factory(width=64, height=48, dtype=torch.float64)
    means, quats, scales = _scene(n=32, seed=1)
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, cam.width, cam.height)
    V, K = cam.viewmat.numpy(), cam.K.numpy()
    R = quat_to_rotmat(quats).numpy()
    h = 1e-6
    for i in range(means.shape[0]):
        mu = means[i].numpy()
        J = np.stack([(_pixel(mu + h * e, V, K) - _pixel(mu - h * e, V, K)) / (2 * h) for e in np.eye(3)], axis=1)
        Sigma = R[i] @ np.diag(scales[i].numpy() ** 2) @ R[i].T
        expected = J @ Sigma @ J.T + EPS2D * np.eye(2)
        a, b, c = proj.conics[i].numpy()
        cov = np.linalg.inv(np.array([[a, b], [b, c]]))
        np.testing.assert_allclose(cov, expected, rtol=1e-6, atol=1e-9)
        lam = np.linalg.eigvalsh(expected).max()
        assert int(proj.radii[i]) == int(np.ceil(3 * np.sqrt(lam))) or not proj.visible[i]


def test_culling_near_far_and_offscreen(camera_factory):
    cam = camera_factory(width=64, height=48, eye=(0.0, 0.0, -2.0), dtype=torch.float64)
    means = torch.tensor([[0.0, 0.0, 0.0],     # in front: visible
                          [0.0, 0.0, -2.5],    # behind the camera
                          [0.0, 0.0, -1.995],  # closer than near (0.01)
                          [0.0, 0.0, 2000.0],  # beyond far (1000)
                          [5.0, 0.0, 0.0],     # far off to the side
                          [1.0, 0.0, 0.0]],    # centre outside the image, 3-sigma disc inside
                         dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 6, dtype=torch.float64)
    scales = torch.full((6, 3), 0.05, dtype=torch.float64)
    scales[5] = 0.2
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, cam.width, cam.height, 0.01, 1000.0)
    assert proj.visible.tolist() == [True, False, False, False, False, True]
    assert float(proj.means2d[5, 0]) > cam.width
    assert proj.radii.dtype == torch.int32
    assert torch.isfinite(proj.conics).all()


def test_culled_gaussians_have_finite_gradients(camera_factory):
    cam = camera_factory(width=32, height=32, eye=(0.0, 0.0, -2.0))
    means = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -2.0], [0.0, 0.0, -3.0]], requires_grad=True)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 3, requires_grad=True)
    scales = torch.full((3, 3), 0.05, requires_grad=True)
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, 32, 32)
    (proj.means2d.sum() + proj.conics.sum()).backward()
    for t in (means, quats, scales):
        assert torch.isfinite(t.grad).all()


def test_normals_are_smallest_axis_and_face_the_camera(camera_factory):
    cam = camera_factory(width=32, height=32, eye=(0.0, 0.0, -2.0), dtype=torch.float64)
    angle = 0.3
    quats = torch.tensor([[np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]] * 2, dtype=torch.float64)
    scales = torch.tensor([[0.1, 0.1, 0.001], [0.1, 0.1, 0.001]], dtype=torch.float64)
    means = torch.zeros(2, 3, dtype=torch.float64)
    proj = project_gaussians(means, quats, scales, cam.viewmat, cam.K, 32, 32)
    n = camera_normals(proj.rot_cam, proj.means_cam, scales)
    # smallest axis = local z rotated by 0.3 rad about x, camera looks along +z: normal flipped to -z side
    expected = -np.array([0.0, -np.sin(angle), np.cos(angle)])
    np.testing.assert_allclose(n[0].numpy(), expected, atol=1e-12)
    assert float((n * proj.means_cam).sum(-1).max()) < 0
