"""Scenes: names, seeds, layout of the cell, the optional bunny asset."""

from __future__ import annotations

import numpy as np
import pytest

from nbs_edge.errors import ConfigError
from nbs_edge.sims import assets
from nbs_edge.sims.scenes import FIRST_OBJECT_ID, build_scene, known_scenes


def test_unknown_scene_lists_the_known_ones():
    with pytest.raises(ConfigError) as err:
        build_scene("teapot")
    for name in ("bunny", "table", "mirror-like", "procedural"):
        assert name in str(err.value)
    assert "teapot" in str(err.value)


@pytest.mark.parametrize("name", known_scenes())
def test_every_scene_is_reproducible_and_objects_rest_on_the_table(name):
    a, b = build_scene(name, seed=3), build_scene(name, seed=3)
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects, strict=True):
        assert np.array_equal(oa.vertices, ob.vertices) and np.array_equal(oa.faces, ob.faces)
    objs = [o for o in a.objects if o.instance_id >= FIRST_OBJECT_ID]
    assert objs and a.target_ids
    for o in objs:
        assert abs(o.vertices[:, 2].min() - 0.0) < 1e-9  # standing on the table top
        xy = 0.5 * (o.vertices[:, :2].min(0) + o.vertices[:, :2].max(0))
        assert np.linalg.norm(xy - a.object_center[:2]) < 0.15
    ids = [o.instance_id for o in a.objects]
    assert len(ids) == len(set(ids)) and 0 not in ids


def test_seeds_change_procedural_scenes_and_object_center_moves_them():
    a, b = build_scene("procedural", seed=1), build_scene("procedural", seed=2)
    va = np.concatenate([o.vertices for o in a.objects if o.instance_id >= FIRST_OBJECT_ID])
    vb = np.concatenate([o.vertices for o in b.objects if o.instance_id >= FIRST_OBJECT_ID])
    assert va.shape != vb.shape or not np.allclose(va, vb)
    moved = build_scene("bunny", seed=0, object_center=(0.4, 0.1, 0.05))
    bunny = moved.object_by_name("bunny")
    assert np.ptp(bunny.vertices[:, 2]) == pytest.approx(0.10)
    assert np.allclose(0.5 * (bunny.vertices[:, :2].min(0) + bunny.vertices[:, :2].max(0)), [0.4, 0.1])


def test_walls_and_table_keep_clear_of_the_arm_and_are_colourful():
    scene = build_scene("bunny")
    for o in scene.objects:
        if o.name.startswith("wall"):
            # nearest wall point in the horizontal plane is more than 1.2 m from the base
            xy = o.vertices[:, :2]
            lo, hi = xy.min(0), xy.max(0)
            nearest = np.clip([0.0, 0.0], lo, hi)
            assert np.linalg.norm(nearest) > 1.2
            pts = np.random.default_rng(0).uniform(lo.tolist() + [0.0], hi.tolist() + [1.5], size=(2000, 3))
            colours = o.texture.evaluate(pts)
            assert colours.std(axis=0).mean() > 0.1  # colour-rich, not a flat paint
    table = scene.object_by_name("table")
    assert table.vertices[:, 2].max() == pytest.approx(0.0)
    assert table.vertices[:, 2].min() < 0.0


def test_mirror_scene_flags_a_specular_target():
    scene = build_scene("mirror-like")
    assert scene.specular_ids and set(scene.specular_ids) <= set(scene.target_ids)


def test_bunny_asset_is_read_from_the_cache_when_present(tmp_path, monkeypatch):
    monkeypatch.setenv("NBS_EDGE_CACHE", str(tmp_path))
    assert assets.bunny_mesh(seed=0).source in ("procedural", "pybullet")
    obj = tmp_path / "assets" / "bunny.obj"
    obj.parent.mkdir(parents=True, exist_ok=True)
    # a y-up tetrahedron standing in for bunny.obj
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nv 0 2 0\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    a = assets.bunny_mesh(seed=0)
    assert a.source == "cache"
    assert np.ptp(a.vertices[:, 2]) == pytest.approx(1.0)  # y (height 2) turned to z, unit height
    assert a.vertices[:, 2].min() == pytest.approx(0.0)


def test_procedural_stand_in_is_smooth_and_closed():
    import trimesh

    a = assets.bunny_mesh(seed=5, use_asset=False)
    m = trimesh.Trimesh(a.vertices, a.faces)
    assert a.source == "procedural" and m.is_watertight
    # geometrically smooth: neighbouring face normals differ by little
    angles = m.face_adjacency_angles
    assert np.percentile(angles, 95) < np.deg2rad(25)


def test_bunny_is_copied_from_pybullet_data_into_the_cache(tmp_path, monkeypatch):
    import sys

    pkg = tmp_path / "site" / "pybullet_data"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "bunny.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nv 0 1 0\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.delitem(sys.modules, "pybullet_data", raising=False)
    cache = tmp_path / "cache"
    monkeypatch.setenv("NBS_EDGE_CACHE", str(cache))
    first = assets.bunny_mesh()
    assert first.source == "pybullet" and (cache / "assets" / "bunny.obj").is_file()
    assert assets.bunny_mesh().source == "cache"
    scene = build_scene("bunny")
    assert scene.meta["bunny"] == "cache" and len(scene.object_by_name("bunny").faces) == 4
