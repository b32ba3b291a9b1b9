"""Model-free masks: colour segmentation split at depth edges."""

from __future__ import annotations

import numpy as np
from priors_fixtures import scene_camera, sphere_view

from nbs_edge.config import MaskConfig
from nbs_edge.priors.masks import make_mask_generator, order_by_area
from nbs_edge.priors.masks_fallback import GraphSegmentMasks, depth_edges
from nbs_edge.priors.views import PriorView


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_depth_edges_by_hand():
    d = np.ones((4, 6), np.float32)
    d[:, 3:] = 2.0
    d[0, 0] = 0  # holes are not edges
    e = depth_edges(d, 0.05)
    assert e[:, 2:4].all() and not e[:, :2].any() and not e[:, 4:].any()
    ramp = np.tile(np.linspace(1.0, 1.2, 6), (4, 1))  # a slanted plane: no edge
    assert not depth_edges(ramp, 0.05).any()


def test_flat_colour_scene_is_split_by_depth_only():
    cam = scene_camera()
    v, r = sphere_view(cam, 30)
    grey = PriorView(np.full_like(v.rgb, 100), v.depth, cam, v.T_world_camera)
    masks = GraphSegmentMasks(MaskConfig(type="fallback")).generate(grey)
    assert max(iou(m, r["object"]) for m in masks) > 0.9
    # without depth the same image is one segment
    no_depth = PriorView(grey.rgb, np.zeros_like(v.depth), cam, v.T_world_camera)
    assert GraphSegmentMasks(MaskConfig(type="fallback")).generate(no_depth).shape[0] == 1


def test_masks_cover_the_image_disjointly_in_area_order():
    cam = scene_camera()
    v, r = sphere_view(cam, 0)
    gen = make_mask_generator(MaskConfig(type="fallback"))
    masks = gen.generate(v)
    assert masks.dtype == bool and masks.shape[1:] == v.shape
    np.testing.assert_array_equal(masks.sum(axis=0), 1)  # a partition: every pixel in one segment
    areas = masks.sum(axis=(1, 2))
    assert np.all(np.diff(areas) <= 0) and areas.min() >= gen.cfg.min_area_px
    # the table (largest) is one mask, the sphere is not merged with it
    assert iou(masks[0], ~r["object"]) > 0.95


def test_order_by_area_drops_small_masks():
    m = np.zeros((3, 5, 5), bool)
    m[0, :1] = True
    m[1, :3] = True
    m[2, 0, 0] = True
    out = order_by_area(m, min_area=2)
    assert [int(x.sum()) for x in out] == [15, 5]
