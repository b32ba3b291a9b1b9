"""Camera corrections: SO(3) exp vs geometry, gradients, left multiplication, growth, pose recovery."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from splat_train_utils import one_thread, one_torch_thread, random_gaussians  # noqa: F401 (autouse fixture)

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, axis_angle_to_matrix, look_at
from nbs_edge.splat.camera_opt import CameraCorrections, correction_matrix, so3_exp
from nbs_edge.splat.losses import l1_loss
from nbs_edge.splat.types import RasterCamera
from nbs_edge.splat.views import TrainingView


@pytest.mark.parametrize("omega", [[0.3, -1.2, 0.5], [1e-5, 2e-5, -1e-5], [0.0, 0.0, 0.0], [3.0, 0.1, 0.0]])
def test_so3_exp_matches_geometry(omega):
    R = so3_exp(torch.tensor(omega, dtype=torch.float64))
    np.testing.assert_allclose(R.numpy(), axis_angle_to_matrix(np.array(omega)), atol=1e-12)


def test_gradients_are_finite_and_correct_at_and_away_from_zero():
    for w in (torch.zeros(6, dtype=torch.float64), torch.tensor([0.2, -0.1, 0.4, 0.1, 0.0, -0.3]).double()):
        w = w.clone().requires_grad_()
        assert torch.autograd.gradcheck(correction_matrix, (w,), eps=1e-6, atol=1e-7)
    w = torch.zeros(6, requires_grad=True)
    (correction_matrix(w) ** 2).sum().backward()
    assert torch.isfinite(w.grad).all()


def test_correction_is_a_left_multiplication_in_the_camera_frame():
    cams = CameraCorrections(2, lr=1e-3)
    with torch.no_grad():
        cams.deltas[1] = torch.tensor([0.0, 0.0, 0.0, 0.1, -0.2, 0.3])
    V = torch.from_numpy(np.linalg.inv(look_at([1.0, 0.5, 0.4], [0, 0, 0]))).float()
    assert torch.equal(cams.apply(0, V), V)
    p_world = torch.tensor([0.1, 0.2, -0.1, 1.0])
    shifted = cams.apply(1, V) @ p_world
    assert torch.allclose(shifted[:3], (V @ p_world)[:3] + torch.tensor([0.1, -0.2, 0.3]), atol=1e-6)
    assert float(cams.penalty(1).detach()) == pytest.approx(0.14)
    with pytest.raises(DataError):
        cams.apply(2, V)


def test_add_views_keeps_corrections_and_moments():
    cams = CameraCorrections(2, lr=1e-2)
    V = torch.eye(4)
    (cams.apply(0, V)[:3, 3].sum() + cams.apply(1, V)[0, 1]).backward()
    cams.step()
    before = cams.deltas.detach().clone()
    m1 = cams.optimizer.state[cams.deltas]["exp_avg"].clone()
    cams.add_views(2)
    assert cams.num_views == 4
    assert torch.equal(cams.deltas.detach()[:2], before) and float(cams.deltas.detach()[2:].abs().sum()) == 0
    state = cams.optimizer.state[cams.deltas]
    assert torch.equal(state["exp_avg"][:2], m1) and float(state["exp_avg"][2:].abs().sum()) == 0
    cams.apply(3, V)[2, 3].backward()
    cams.step()
    assert float(cams.deltas.detach()[3].abs().sum()) > 0


def test_recovers_a_perturbed_pose():
    with one_thread():
        _recover_pose()


def _recover_pose() -> None:
    model = random_gaussians(250, seed=3, scale=0.05)
    cam = PinholeCamera.from_fov(32, 32, 60)
    T_true = look_at([1.2, 0.1, 0.5], [0, 0, 0])
    view = TrainingView(torch.zeros(32, 32, 3), cam, T_true)
    with torch.no_grad():
        target = model.render(view.raster_camera, 0, extras=False, backend="auto").color
    true_delta = torch.tensor([0.02, -0.03, 0.015, 0.02, -0.015, 0.01])
    V_bad = torch.linalg.inv(correction_matrix(true_delta)) @ view.raster_camera.viewmat
    cams = CameraCorrections(1, lr=3e-3)
    for p in model.params.values():
        p.requires_grad_(False)
    for _ in range(60):
        rc = RasterCamera(cams.apply(0, V_bad), view.raster_camera.K, 32, 32)
        out = model.render(rc, 0, extras=False, backend="auto")
        l1_loss(out.color, target).backward()
        cams.step()
    err0 = float(true_delta.norm())
    err = float((cams.deltas.detach()[0] - true_delta).norm())
    assert err < 0.3 * err0, (err, err0)
