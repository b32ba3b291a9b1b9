"""Real SH basis (3DGS/gsplat convention) against closed-form identities: orthonormality on the sphere,
the addition theorem (band energy is constant), the degree-1 formula and the DC constant."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat.sh import eval_sh, sh_basis


def _sphere_quadrature(n_theta: int = 64, n_phi: int = 128) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss-Legendre in cos(theta) x uniform in phi: exact for polynomials of the degrees used here."""
    x, w = np.polynomial.legendre.leggauss(n_theta)
    phi = np.arange(n_phi) * 2 * np.pi / n_phi
    ct, ph = np.meshgrid(x, phi, indexing="ij")
    st = np.sqrt(1 - ct**2)
    dirs = np.stack([st * np.cos(ph), st * np.sin(ph), ct], -1).reshape(-1, 3)
    weights = (w[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None]).reshape(-1)
    return torch.tensor(dirs), torch.tensor(weights)


def test_basis_is_orthonormal():
    dirs, weights = _sphere_quadrature()
    Y = sh_basis(3, dirs)  # [M, 16]
    gram = (Y * weights[:, None]).T @ Y
    np.testing.assert_allclose(gram.numpy(), np.eye(16), atol=1e-10)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_addition_theorem_band_energy(degree):
    dirs = torch.nn.functional.normalize(torch.randn(500, 3, dtype=torch.float64), dim=-1)
    Y = sh_basis(degree, dirs)
    for band in range(degree + 1):
        energy = (Y[:, band * band:(band + 1) ** 2] ** 2).sum(-1)
        np.testing.assert_allclose(energy.numpy(), (2 * band + 1) / (4 * math.pi), rtol=1e-12)


def test_low_order_closed_forms_and_eval():
    dirs = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=-1)
    coeffs = torch.randn(50, 16, 3, dtype=torch.float64)
    c0 = 0.5 / math.sqrt(math.pi)
    c1 = math.sqrt(3 / (4 * math.pi))
    x, y, z = dirs.unbind(-1)
    expected1 = c0 * coeffs[:, 0] + c1 * (-y[:, None] * coeffs[:, 1] + z[:, None] * coeffs[:, 2] - x[:, None] * coeffs[:, 3])
    torch.testing.assert_close(eval_sh(1, coeffs, dirs), expected1)
    torch.testing.assert_close(eval_sh(0, coeffs, dirs), c0 * coeffs[:, 0])
    # degree 3 = explicit sum over the basis (only the first 16 coefficients used)
    torch.testing.assert_close(eval_sh(3, coeffs, dirs), torch.einsum("nk,nkc->nc", sh_basis(3, dirs), coeffs))


def test_bad_shapes_raise_data_error():
    dirs = torch.nn.functional.normalize(torch.randn(4, 3), dim=-1)
    with pytest.raises(DataError, match="coeffs"):
        eval_sh(2, torch.zeros(4, 4, 3), dirs)
    with pytest.raises(DataError, match="dirs"):
        eval_sh(0, torch.zeros(4, 1, 3), dirs[:3])
    with pytest.raises(DataError, match="degree"):
        eval_sh(4, torch.zeros(4, 25, 3), dirs)
