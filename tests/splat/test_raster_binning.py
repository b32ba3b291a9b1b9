"""Tile binning against a brute-force loop: each visible Gaussian is listed in exactly the tiles its
3-sigma square touches, each tile's list is in increasing depth, and offsets delimit the tiles."""

from __future__ import annotations

import math

import torch

from nbs_edge.splat.binning import TILE_SIZE, bin_gaussians


def test_binning_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    n, width, height = 400, 70, 50
    means2d = torch.rand(n, 2, generator=g) * torch.tensor([90.0, 70.0]) - 10
    radii = torch.randint(0, 20, (n,), generator=g, dtype=torch.int32)
    depths = torch.rand(n, generator=g) * 5
    bins = bin_gaussians(means2d, radii, depths, width, height)
    tiles_x, tiles_y = math.ceil(width / TILE_SIZE), math.ceil(height / TILE_SIZE)
    expected: dict[int, list[int]] = {t: [] for t in range(tiles_x * tiles_y)}
    for i in sorted(range(n), key=lambda i: (float(depths[i]), i)):
        r = int(radii[i])
        if r == 0:
            continue
        x, y = float(means2d[i, 0]), float(means2d[i, 1])
        x0 = min(max(0, math.floor((x - r) / TILE_SIZE)), tiles_x)
        x1 = min(max(0, math.floor((x + r) / TILE_SIZE + 1)), tiles_x)
        y0 = min(max(0, math.floor((y - r) / TILE_SIZE)), tiles_y)
        y1 = min(max(0, math.floor((y + r) / TILE_SIZE + 1)), tiles_y)
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                expected[ty * tiles_x + tx].append(i)
    assert bins.tiles_x == tiles_x and bins.tiles_y == tiles_y
    assert bins.num_intersections == sum(len(v) for v in expected.values()) > n
    for t, ids in expected.items():
        got = bins.isect_gauss[bins.tile_offsets[t]:bins.tile_offsets[t + 1]].tolist()
        assert got == ids, t
        assert torch.all(bins.isect_tile[bins.tile_offsets[t]:bins.tile_offsets[t + 1]] == t)


def test_binning_with_nothing_visible():
    bins = bin_gaussians(torch.zeros(5, 2), torch.zeros(5, dtype=torch.int32), torch.ones(5), 32, 32)
    assert bins.num_intersections == 0
    assert bins.tile_offsets.tolist() == [0, 0, 0, 0, 0]
