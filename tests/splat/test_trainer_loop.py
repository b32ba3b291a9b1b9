"""Trainer loop mechanics: view sampling, views added mid-run, callbacks, threads, schedules, losses."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from splat_train_utils import fast_config, one_torch_thread, perturbed_init, scene  # noqa: F401 (autouse fixture)

from nbs_edge.config import SplatConfig, TrainConfig
from nbs_edge.errors import DataError
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer, scene_extent_of


@pytest.fixture(scope="module")
def small_scene():
    return scene(n=80, size=16, views=4, seed=5)


def _trainer(small_scene, views=None, **kw):
    gt, all_views = small_scene
    cfg, splat = fast_config(steps=50, warmup=2, every=3)
    return Trainer(perturbed_init(gt), all_views[:3] if views is None else views, cfg, splat, **kw)


def test_every_view_once_per_epoch_and_new_view_next(small_scene):
    t = _trainer(small_scene)
    seen = [t.step().view for _ in range(6)]
    assert sorted(seen[:3]) == [0, 1, 2] and sorted(seen[3:]) == [0, 1, 2]
    index = t.add_view(small_scene[1][3])
    assert index == 3 and t.cameras.num_views == 4
    assert t.step().view == 3  # the new view is trained on at once
    assert t.cameras.deltas.shape == (4, 6)


def test_callbacks_every_k_steps_outside_the_lock(small_scene):
    t = _trainer(small_scene)
    calls = []

    def cb(trainer, step):
        # another thread can take the trainer lock while a callback runs (no deadlock)
        th = threading.Thread(target=lambda: trainer.add_view(small_scene[1][3]))
        th.start()
        th.join(timeout=5)
        assert not th.is_alive()
        calls.append(step)

    t.every(4, cb)
    t.train(9)
    assert calls == [4, 8] and len(t.views) == 5
    with pytest.raises(DataError):
        t.every(0, cb)


def test_step_from_a_worker_thread_while_views_are_added(small_scene):
    t = _trainer(small_scene, views=small_scene[1][:2])
    errors = []

    def work():
        try:
            t.train(12)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    th = threading.Thread(target=work)
    th.start()
    for v in small_scene[1][2:]:
        t.add_view(v)
        snap = t.snapshot()
        assert snap.num_gaussians == len(snap.means)
    th.join(timeout=60)
    assert not errors and t.step_count == 12 and len(t.views) == 4
    assert t.cameras.num_views == 4


def test_schedules_sh_degree_means_lr_and_densify(small_scene):
    t = _trainer(small_scene)
    assert [t.active_sh_degree(s) for s in (0, 9, 10, 25, 1000)] == [0, 0, 1, 2, 2]
    t.train(7)
    lr = next(g["lr"] for g in t.optimizer.param_groups if g["name"] == "means")
    expected = t.scene_extent * 1.6e-4 * (1.6e-6 / 1.6e-4) ** (7 / 50)
    assert lr == pytest.approx(expected, rel=1e-9)
    assert t.strategy.refinements == 2  # steps 3 and 6 (after a 2-step warm-up)
    # after clone/split/prune the optimizer holds exactly the model's tensors, with matching state rows
    by_name = {g["name"]: g["params"][0] for g in t.optimizer.param_groups}
    stated = [name for name, p in t.model.params.items() if t.optimizer.state.get(p)]
    assert {"means", "scales", "quats", "opacities", "sh0"} <= set(stated)  # shN: no gradient at SH degree 0
    for name, p in t.model.params.items():
        assert by_name[name] is p
        if name in stated:
            assert t.optimizer.state[p]["exp_avg"].shape == p.shape
    assert set(t.optimizer.state) <= set(t.model.params.values())
    assert t.strategy.grad2d.shape == (t.model.num_gaussians,)


def test_scene_extent_from_cameras_and_points(small_scene):
    gt, views = small_scene
    centres = np.stack([v.T_world_camera[:3, 3] for v in views])
    expected = 1.1 * np.linalg.norm(centres - centres.mean(0), axis=1).max()
    assert scene_extent_of(views, gt) == pytest.approx(expected)
    pts = Gaussians.create(torch.tensor([[0.0, 0, 0], [2.0, 0, 0], [1.0, 0, 0]]), torch.full((3, 3), 0.1))
    assert scene_extent_of(views[:1], pts) == pytest.approx(1.1)
    assert scene_extent_of([], Gaussians.empty()) == 1.0


def test_loss_terms_follow_the_config(small_scene):
    t = _trainer(small_scene)
    terms = {k for _ in range(3) for k in t.step().terms}
    assert {"rgb_l1", "ssim", "depth", "depth_tv", "scale_reg", "normal", "flatten", "mask_bce",
            "camera_l2"} <= terms
    gt, views = small_scene
    cfg = TrainConfig(steps=10)
    cfg.losses.depth_mode = "none"
    cfg.losses.normal = 0
    cfg.losses.mask_bce = 0
    cfg.camera_opt.enabled = False
    t2 = Trainer(perturbed_init(gt), views[:2], cfg, SplatConfig(torch_threads=1))
    r = t2.step()
    assert set(r.terms) == {"rgb_l1", "ssim"}
    assert float(t2.cameras.deltas.detach().abs().sum()) == 0
    cfg.losses.depth_mode = "mse"
    r = Trainer(perturbed_init(gt), views[:2], cfg, SplatConfig(torch_threads=1)).step()
    assert "depth" in r.terms and r.terms["depth"] > 0


def test_random_background_is_drawn_from_the_trainer_rng(small_scene):
    a = _trainer(small_scene, seed=11)
    b = _trainer(small_scene, seed=11)
    c = _trainer(small_scene, seed=12)
    la = [a.step().loss for _ in range(3)]
    assert la == [b.step().loss for _ in range(3)]
    assert la != [c.step().loss for _ in range(3)]


def test_progress_bar_run_and_ply_export(small_scene, tmp_path):
    from nbs_edge.splat.ply import load_ply

    t = _trainer(small_scene)
    results = t.train(3, progress=True)
    assert len(results) == 3 and t.step_count == 3
    back = load_ply(t.export_ply(tmp_path / "m.ply"))
    assert torch.equal(back.params["means"], t.model.params["means"].detach())


def test_refined_pose_applies_the_learned_correction(small_scene):
    from nbs_edge.geometry import axis_angle_to_matrix, inverse, make_pose

    t = _trainer(small_scene)
    t.train(4)
    for i in range(3):
        d = t.cameras.deltas.detach()[i].double().numpy()
        assert np.abs(d).sum() > 0
        C = make_pose(axis_angle_to_matrix(d[:3]), d[3:])
        expected = inverse(C @ inverse(t.views[i].T_world_camera))
        np.testing.assert_allclose(t.refined_pose(i), expected, atol=1e-6)


def test_step_reports_its_phases(small_scene):
    t = _trainer(small_scene)
    r = t.step()
    from nbs_edge.splat.trainer import PHASES

    assert tuple(r.phases) == PHASES and all(v >= 0 for v in r.phases.values())
    assert sum(r.phases.values()) <= r.seconds + 1e-6 and r.phases["render"] > 0 and r.phases["backward"] > 0
