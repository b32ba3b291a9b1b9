"""Bad input gives typed errors and never corrupts a running trainer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from splat_train_utils import fast_config, one_torch_thread, perturbed_init, scene  # noqa: F401 (autouse fixture)

from nbs_edge.config import SplatConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.splat.checkpoint import FORMAT, write_checkpoint
from nbs_edge.splat.model import PARAM_NAMES, Gaussians
from nbs_edge.splat.trainer import Trainer
from nbs_edge.splat.views import TrainingView


@pytest.fixture(scope="module")
def small_scene():
    return scene(n=80, size=16, views=3, seed=4)


def _trainer(small_scene):
    gt, views = small_scene
    cfg, splat = fast_config(steps=30, warmup=2, every=3)
    t = Trainer(perturbed_init(gt), views, cfg, splat, seed=3)
    t.train(4)
    return t


def _snapshot(t: Trainer) -> dict:
    opt = {k: {s: v.clone() for s, v in t.optimizer.state[t.model.params[k]].items()} for k in PARAM_NAMES}
    return {"params": {k: t.model.params[k].detach().clone() for k in PARAM_NAMES}, "opt": opt,
            "grad2d": t.strategy.grad2d.clone(), "count": t.strategy.count.clone(), "step": t.step_count,
            "rng": t.generator.get_state().clone(), "order": list(t._order), "cams": t.cameras.deltas.detach().clone(),
            "views": len(t.views)}


def _assert_unchanged(t: Trainer, snap: dict) -> None:
    now = _snapshot(t)
    for k in PARAM_NAMES:
        assert torch.equal(now["params"][k], snap["params"][k]), k
        for s in snap["opt"][k]:
            assert torch.equal(now["opt"][k][s], snap["opt"][k][s]), (k, s)
    for key in ("grad2d", "count", "rng", "cams"):
        assert torch.equal(now[key], snap[key]), key
    assert (now["step"], now["order"], now["views"]) == (snap["step"], snap["order"], snap["views"])


def _view(image=None, camera=None, **kw):
    cam = camera or PinholeCamera.from_fov(16, 16, 60)
    img = torch.rand(cam.height, cam.width, 3) if image is None else image
    return TrainingView(img, cam, look_at([1.2, 0, 0.5], [0, 0, 0]), **kw)


def test_bad_views_are_rejected_with_data_errors():
    nan = torch.rand(16, 16, 3)
    nan[3, 4, 1] = float("nan")
    with pytest.raises(DataError, match="NaN"):
        _view(nan)
    inf = torch.rand(16, 16, 3)
    inf[0, 0, 0] = float("inf")
    with pytest.raises(DataError, match="NaN or inf"):
        _view(inf)
    with pytest.raises(DataError):  # zero-size image
        _view(torch.zeros(0, 16, 3))
    with pytest.raises(DataError):  # zero-size camera
        PinholeCamera(0, 16, 10.0, 10.0, 8.0, 8.0)
    with pytest.raises(DataError, match="focal"):
        PinholeCamera(16, 16, -10.0, 10.0, 8.0, 8.0)
    with pytest.raises(DataError, match="focal"):
        PinholeCamera(16, 16, 10.0, 0.0, 8.0, 8.0)
    with pytest.raises(DataError, match="image"):
        _view(torch.rand(16, 15, 3))
    with pytest.raises(DataError, match="depth"):
        _view(depth=torch.ones(3, 3))
    normals = torch.zeros(16, 16, 3)
    normals[0, 0, 0] = float("nan")
    with pytest.raises(DataError, match="normals"):
        _view(normals=normals)
    with pytest.raises(DataError, match="distortion"):
        _view(camera=PinholeCamera(16, 16, 12.0, 12.0, 8.0, 8.0, (0.1, 0.0, 0.0, 0.0)))
    with pytest.raises(DataError, match="rigid"):
        TrainingView(torch.rand(16, 16, 3), PinholeCamera.from_fov(16, 16, 60), np.eye(4) * 2)
    # NaN depth means "no reading": stored as 0, not rejected
    d = torch.ones(16, 16)
    d[2, 2] = float("nan")
    assert float(_view(depth=d).depth[2, 2]) == 0.0


def test_rejected_view_and_step_leave_the_trainer_unchanged(small_scene):
    t = _trainer(small_scene)
    snap = _snapshot(t)
    with pytest.raises(DataError):
        t.add_view("not a view")  # type: ignore[arg-type]
    _assert_unchanged(t, snap)
    # a view whose image got corrupted after validation (e.g. shared buffer): the step is refused
    victim = t.views[t._order[-1]] if t._order else t.views[0]
    good = victim.image.clone()
    victim.image[0, 0, 0] = float("nan")
    if not t._order:
        t._order = [0]
        snap = _snapshot(t)
    with pytest.raises(DataError, match="non-finite"):
        t.step()
    _assert_unchanged(t, snap)
    victim.image.copy_(good)
    r = t.step()
    assert r.step == snap["step"] + 1 and np.isfinite(r.loss)


def test_non_finite_gradient_is_refused(small_scene):
    t = _trainer(small_scene)
    snap = _snapshot(t)
    hook = t.model.params["sh0"].register_hook(lambda g: g * float("nan"))
    with pytest.raises(DataError, match="gradient of \\['sh0'\\]"):
        t.step()
    hook.remove()
    _assert_unchanged(t, snap)
    t.step()
    assert t.step_count == snap["step"] + 1


def test_nan_parameters_are_rejected():
    raw = Gaussians.raw_params(torch.zeros(3, 3), torch.full((3, 3), 0.1))
    raw["means"][1, 2] = float("nan")
    with pytest.raises(DataError, match="means"):
        Gaussians(raw)
    m = Gaussians.create(torch.zeros(3, 3), torch.full((3, 3), 0.1))
    with torch.no_grad():
        m.params["opacities"][0] = float("inf")
    with pytest.raises(DataError, match="opacities"):
        Trainer(m, [_view()], splat=SplatConfig(torch_threads=1))


def test_empty_model_trains_without_crashing():
    t = Trainer(Gaussians.empty(), [_view(), _view()], splat=SplatConfig(torch_threads=1))
    r = t.step()
    assert r.num_gaussians == 0 and np.isfinite(r.loss) and t.step_count == 1
    t.train(3)
    out = t.model.render(t.views[0].raster_camera, background=torch.tensor([0.3, 0.2, 0.1]))
    assert torch.allclose(out.color[..., :3], torch.tensor([0.3, 0.2, 0.1]).expand(16, 16, 3))
    # Gaussians can be added to the empty model and training goes on with a consistent optimizer
    g = torch.Generator().manual_seed(0)
    assert t.add_gaussians((torch.rand(20, 3, generator=g) - 0.5) * 0.3, torch.full((20, 3), 0.05)) == 20
    before = t.model.means.detach().clone()
    t.train(3)
    assert t.model.num_gaussians == 20 and not torch.equal(t.model.means.detach(), before)


def test_step_without_views_is_an_error():
    with pytest.raises(DataError, match="no training views"):
        Trainer(Gaussians.empty(), splat=SplatConfig(torch_threads=1)).step()


def test_incompatible_or_corrupt_checkpoint_leaves_trainer_unchanged(small_scene, tmp_path):
    t = _trainer(small_scene)
    snap = _snapshot(t)
    good = t.state_dict()
    write_checkpoint({**good}, tmp_path / "ok.pt")
    torch.save({**good, "format": FORMAT, "version": 99}, tmp_path / "v99.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    bad_model = {**good, "model": {**good["model"], "version": 7}}
    write_checkpoint(bad_model, tmp_path / "badmodel.pt")
    wrong_sizes = {**good, "strategy": {**good["strategy"], "grad2d": torch.zeros(3), "count": torch.zeros(3)}}
    write_checkpoint(wrong_sizes, tmp_path / "sizes.pt")
    for name in ("v99.pt", "junk.pt", "badmodel.pt", "sizes.pt", "missing.pt"):
        with pytest.raises(DataError):
            t.load_checkpoint(tmp_path / name)
        _assert_unchanged(t, snap)
    t.load_checkpoint(tmp_path / "ok.pt")
    _assert_unchanged(t, snap)
