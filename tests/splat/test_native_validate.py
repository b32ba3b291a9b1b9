"""The native input screening (kernel.inputs_certainly_valid, csrc/validate.c) against the torch checks of
rasterize.validate_inputs: it passes exactly the inputs the torch checks accept (up to its stricter
near-zero-quaternion margin), refuses every kind of bad value at any Gaussian, and rasterize keeps naming
the argument of the torch path."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat import kernel
from nbs_edge.splat.rasterize import validate_inputs
from nbs_edge.splat.types import RasterCamera

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")
N = 257


def _inputs(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"means": torch.randn(N, 3, generator=g), "quats": torch.randn(N, 4, generator=g),
            "scales": 0.1 + torch.rand(N, 3, generator=g), "opacities": torch.rand(N, generator=g),
            "colors": torch.rand(N, 3, generator=g), "background": torch.rand(3, generator=g)}


def _camera() -> RasterCamera:
    K = torch.tensor([[50.0, 0.0, 16.0], [0.0, 50.0, 16.0], [0.0, 0.0, 1.0]])
    return RasterCamera(viewmat=torch.eye(4), K=K, width=32, height=32)


def _torch_accepts(t: dict[str, torch.Tensor]) -> bool:
    try:
        validate_inputs(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], _camera(),
                        t["background"])
    except DataError:
        return False
    return True


def _screen(t: dict[str, torch.Tensor]) -> bool:
    return kernel.inputs_certainly_valid(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"],
                                         t["background"])


BAD = [("means", (5, 1), float("nan")), ("means", (N - 1, 2), float("inf")), ("quats", (0, 3), float("-inf")),
       ("scales", (17, 0), 0.0), ("scales", (200, 2), -1e-3), ("scales", (3, 1), float("nan")),
       ("opacities", (9,), 1.0001), ("opacities", (N - 1,), -1e-7), ("opacities", (4,), float("nan")),
       ("colors", (128, 2), float("inf")), ("background", (1,), float("nan"))]


def test_valid_inputs_pass_both():
    t = _inputs()
    t["opacities"][0], t["opacities"][1] = 0.0, 1.0  # the closed interval's ends are valid
    assert _screen(t) and _torch_accepts(t)


@pytest.mark.parametrize("name, index, value", BAD)
def test_each_bad_value_is_refused_by_both(name, index, value):
    t = _inputs(1)
    t[name][index] = value
    assert not _screen(t)
    assert not _torch_accepts(t)


def test_zero_quaternion_is_refused_and_named():
    t = _inputs(2)
    t["quats"][33] = 0.0
    assert not _screen(t)
    with pytest.raises(DataError, match="zero quaternion"):
        validate_inputs(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], _camera(), None)


def test_bad_value_is_still_named_by_the_torch_checks():
    t = _inputs(3)
    t["scales"][101, 1] = float("nan")
    with pytest.raises(DataError, match=r"scales contains NaN or inf \(first at Gaussian 101\)"):
        validate_inputs(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], _camera(), None)


def test_other_layouts_defer_to_torch():
    t = _inputs(4)
    assert not kernel.inputs_certainly_valid(t["means"].double(), t["quats"], t["scales"], t["opacities"],
                                             t["colors"], None)
    assert not kernel.inputs_certainly_valid(t["means"].T.contiguous().T, t["quats"], t["scales"],
                                             t["opacities"], t["colors"], None)
    assert _torch_accepts(t)


def test_random_inputs_agree_with_torch():
    g = torch.Generator().manual_seed(5)
    for trial in range(40):
        t = _inputs(10 + trial)
        name, index, value = BAD[int(torch.randint(len(BAD), (1,), generator=g))]
        if trial % 2:
            t[name][index] = value
        assert _screen(t) == _torch_accepts(t), (trial, name, index, value)
