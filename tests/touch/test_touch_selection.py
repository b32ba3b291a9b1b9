"""Touch scoring: equal to the view scorer with depth-only weights on object Gaussians, pull-back, anytime."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nbs_edge.config import FisherConfig, TouchConfig
from nbs_edge.fisher.hessian import compute_hessian
from nbs_edge.fisher.params import GEOMETRY_WIDTH, GaussianParams
from nbs_edge.fisher.scoring import HTrain
from nbs_edge.fisher.selection import FisherStrategy, SelectionContext
from nbs_edge.geometry import inverse, look_at
from nbs_edge.splat.types import RasterCamera
from nbs_edge.touch.candidates import TouchCandidate, object_probability, sensor_pose
from nbs_edge.touch.selection import (
    DEPTH_ONLY,
    FisherTouchStrategy,
    NoTouchStrategy,
    RandomTouchStrategy,
    make_touch_strategy,
)
from tests.torch_threads import one_thread
from tests.touch.touch_models import concat, sphere_model

CENTRE = np.array([0.5, 0.0, 0.1])
R_OBJ = 0.04
CFG = TouchConfig()
FISHER = FisherConfig(method="exact")


def candidate(normal, distance=CFG.gel_radius_m, radius=R_OBJ, centre=CENTRE) -> TouchCandidate:
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    p = centre + radius * n
    T = sensor_pose(p, n, distance)
    return TouchCandidate(0, p, n, T, T, T, None, True, "ok")


@pytest.fixture(scope="module")
def scene():
    obj = sphere_model(500, CENTRE, R_OBJ, seed=0)
    clutter = sphere_model(150, CENTRE + [0.0, 0.07, -0.03], 0.025, object_logit=-4.0, seed=1)  # non-object
    model = concat(obj, clutter)
    cam = RasterCamera(torch.eye(4), torch.tensor([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]), 64, 48)
    h_train = None
    with one_thread():
        for eye in ([0.5, -0.35, 0.3], [0.2, 0.0, 0.35]):  # two views from one side
            T = look_at(eye, CENTRE)
            view = RasterCamera(torch.from_numpy(inverse(T)).float(), cam.K, cam.width, cam.height)
            params = GaussianParams.from_model(model, view, rgb_only=False)
            h = compute_hessian(params, view, "exact")
            h_train = h_train or HTrain(model.num_gaussians, h.rgb.shape[1])
            h_train.add(h)
    return model, h_train


def test_scores_equal_the_view_scorer_on_the_whole_model(scene):
    model, h_train = scene
    cands = [candidate(n) for n in ([0, -1, 0.3], [0, 1, 0.2], [1, 0, 0.5], [-1, -0.2, 0.1])]
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select(cands, model, h_train)
        assert sel.n_scored == 4 and not sel.errors
        cams = [c for c in sel.cameras if c is not None]
        ctx = SelectionContext(params=lambda c: GaussianParams.from_model(model, c, rgb_only=False), h_train=h_train,
                               object_prob=object_probability(model))
        ref = FisherStrategy(DEPTH_ONLY, FISHER.lambda_, method="exact").select(cams, ctx)
    np.testing.assert_allclose(sel.scores, ref.scores, rtol=1e-4)
    assert min(sel.scores) > 0 and sel.best == ref.best == int(np.argmax(sel.scores))


def test_only_object_gaussians_count(scene):
    model, h_train = scene
    cands = [candidate([0, -1, 0.3]), candidate([0, 1, 0.0], radius=0.025, centre=CENTRE + [0, 0.07, -0.03])]
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select(cands, model, h_train)
    assert sel.scores[0] > 0 and sel.scores[1] == 0.0  # the second camera sees only the clutter sphere
    model2 = concat(sphere_model(500, CENTRE, R_OBJ, seed=0, object_logit=-4.0))
    with one_thread():
        assert FisherTouchStrategy(CFG, FISHER).select(cands[:1], model2).scores == [0.0]


def test_unobserved_side_scores_higher(scene):
    model, h_train = scene  # the training views looked from -y and from -x above
    seen, unseen = candidate([0, -1, 0.6]), candidate([0.3, 1, 0.1])
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select([seen, unseen], model, h_train)
    assert sel.scores[1] > 3 * sel.scores[0] and sel.best == 1


def test_camera_inside_the_object_is_pulled_back_until_it_renders():
    big = sphere_model(1500, CENTRE, 0.06, disc_mm=4.0)
    n = np.array([0.0, 0.0, 1.0])
    # a gel centre so deep that the nominal camera (offset behind it) sits 15 mm inside the sphere
    inside = candidate(n, distance=-(CFG.camera_offset_m + 0.015), radius=0.06)
    cam_nominal = inside.T_base_sensor[:3, 3] - CFG.camera_offset_m * inside.T_base_sensor[:3, 2]
    assert np.linalg.norm(cam_nominal - CENTRE) < 0.06 - 0.01
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select([inside, candidate(n, radius=0.06)], big)
    assert sel.n_scored == 2 and sel.pullback_m[1] == 0.0
    back = sel.pullback_m[0]
    assert back > 0 and math.isclose(back / CFG.pullback_step_m, round(back / CFG.pullback_step_m))
    cam_world = -sel.cameras[0].viewmat[:3, :3].T.double() @ sel.cameras[0].viewmat[:3, 3].double()
    assert np.linalg.norm(cam_world.numpy() - CENTRE) > 0.06  # it stopped once outside, where it sees the surface
    with one_thread():  # one step less would not have rendered
        strat = FisherTouchStrategy(CFG.model_copy(update={"pullback_max_m": back - CFG.pullback_step_m}), FISHER)
        assert 0 in strat.select([inside], big).errors


def test_a_candidate_looking_at_nothing_is_unscored_and_the_others_go_on(scene):
    model, h_train = scene
    away = candidate([0, -1, 0.3])
    away.T_base_sensor = sensor_pose(away.point + [0, -0.3, 0], np.array([0, 1.0, 0]), 0.015)  # faces away
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select([away, candidate([0, -1, 0.3])], model, h_train)
    assert math.isnan(sel.scores[0]) and "renders no depth" in sel.errors[0]
    assert sel.best == 1 and sel.chosen == [1] and sel.ranked() == [1]


def test_anytime_budget_scores_at_least_one(scene):
    model, h_train = scene
    cands = [candidate(n) for n in ([0, -1, 0.3], [0, 1, 0.2], [1, 0, 0.5])]
    with one_thread():
        sel = FisherTouchStrategy(CFG, FISHER).select(cands, model, h_train, budget_s=0.0)
    assert sel.n_scored == 1 and sel.best == 0 and all(math.isnan(s) for s in sel.scores[1:])


def test_h_train_of_another_model_is_refused(scene):
    model, _ = scene
    from nbs_edge.errors import DataError

    with pytest.raises(DataError, match="remap"):
        FisherTouchStrategy(CFG, FISHER).select([candidate([0, 0, 1])], model, HTrain(3, GEOMETRY_WIDTH + 4))


def test_random_none_and_the_factory():
    cands = [candidate(n) for n in ([0, -1, 0.3], [0, 1, 0.2], [1, 0, 0.5])]
    a = RandomTouchStrategy(seed=3).select(cands)
    b = RandomTouchStrategy(seed=3).select(cands)
    assert a.scores == b.scores and a.best == int(np.argmax(a.scores)) and a.n_scored == 3
    none = NoTouchStrategy().select(cands)
    assert none.best is None and none.chosen == [] and none.n_scored == 0 and none.strategy == "none"
    for name, cls in (("fisher-touch", FisherTouchStrategy), ("random-touch", RandomTouchStrategy),
                      ("none", NoTouchStrategy)):
        assert isinstance(make_touch_strategy(TouchConfig(strategy=name)), cls)
    assert FisherTouchStrategy(CFG).select([], None).best is None
