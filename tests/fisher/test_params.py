"""GaussianParams validation and layout (the SH coefficient Hessian: test_sh_hessian.py)."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.fisher.params import GaussianParams, layout
from tests.fisher.conftest import make_params


def test_layout_and_normalised_quats():
    assert layout(3)["colors"] == slice(11, 14) and layout(1)["quats"] == slice(6, 10)
    assert layout(3, 4)["colors"] == slice(11, 23)
    p = make_params(5)
    torch.testing.assert_close(p.quats.norm(dim=1), torch.ones(5, dtype=torch.float64))


def test_bad_shapes_are_typed_errors():
    z = torch.zeros(3, 3)
    with pytest.raises(DataError, match="quats"):
        GaussianParams(z, torch.zeros(3, 3), z, torch.zeros(3), z)
    with pytest.raises(DataError, match="sh_jac"):
        GaussianParams(z, torch.ones(3, 4), z + 1, torch.zeros(3), z, sh_jac=torch.zeros(3, 4, 2))
    with pytest.raises(DataError, match="zero quaternion"):
        GaussianParams(z, torch.zeros(3, 4), z + 1, torch.zeros(3), z)

