"""sims.truth.object_surface: area-weighted samples on the target objects' meshes, the same for the same scene."""

from __future__ import annotations

import numpy as np
import trimesh

from nbs_edge.sims.scenes import build_scene
from nbs_edge.sims.truth import object_surface


def test_samples_lie_on_the_target_meshes_only():
    scene = build_scene("table", 0)  # two targets: the bunny and the vase
    pts = object_surface(scene)
    assert pts.shape == (20_000, 3)
    np.testing.assert_array_equal(pts, object_surface(build_scene("table", 0)))
    targets = [o for o in scene.objects if o.is_target]
    meshes = [trimesh.Trimesh(o.vertices, o.faces, process=False) for o in targets]
    sub = pts[::100]
    dist = np.min([np.abs(trimesh.proximity.closest_point(m, sub)[1]) for m in meshes], axis=0)
    assert dist.max() < 1e-6
    table = scene.object_by_name("table") if any(o.name == "table" for o in scene.objects) else None
    if table is not None:
        d_table = np.abs(trimesh.proximity.closest_point(trimesh.Trimesh(table.vertices, table.faces), sub)[1])
        assert np.median(d_table) > 0.01
    near = [np.abs(trimesh.proximity.closest_point(m, sub)[1]) < 1e-6 for m in meshes]
    assert all(n.mean() > 0.1 for n in near)  # both objects are sampled
