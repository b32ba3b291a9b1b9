"""Tile binning: one (tile, Gaussian) intersection per tile a Gaussian's 3-sigma square touches,
sorted by tile then depth. Vectorised (repeat_interleave + sort), no Python loop."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

TILE_SIZE = 16


@dataclass
class TileBins:
    """Intersections sorted by (tile id, depth); tile t owns rows tile_offsets[t]:tile_offsets[t+1]."""

    isect_gauss: Tensor  # [M] int32 Gaussian index of each intersection
    isect_tile: Tensor  # [M] int64 tile id (row-major, tiles_x per row)
    tile_offsets: Tensor  # [tiles_y * tiles_x + 1] int32
    tiles_x: int
    tiles_y: int
    width: int
    height: int

    @property
    def num_intersections(self) -> int:
        return int(self.isect_gauss.shape[0])


def tile_grid(width: int, height: int, tile: int = TILE_SIZE) -> tuple[int, int]:
    return (width + tile - 1) // tile, (height + tile - 1) // tile


def bin_gaussians(means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int,
                  tile: int = TILE_SIZE) -> TileBins:
    """means2d [N,2], radii [N] int (0 = culled), depths [N] -> TileBins (no gradients)."""
    tiles_x, tiles_y = tile_grid(width, height, tile)
    device = means2d.device
    with torch.no_grad():
        vis = torch.nonzero(radii > 0).squeeze(1)
        order = vis[torch.argsort(depths[vis].float(), stable=True)]  # front to back
        m = means2d[order].float()
        r = radii[order].float()
        tx0 = torch.clamp(torch.floor((m[:, 0] - r) / tile), 0, tiles_x).long()
        tx1 = torch.clamp(torch.floor((m[:, 0] + r) / tile + 1), 0, tiles_x).long()
        ty0 = torch.clamp(torch.floor((m[:, 1] - r) / tile), 0, tiles_y).long()
        ty1 = torch.clamp(torch.floor((m[:, 1] + r) / tile + 1), 0, tiles_y).long()
        wx = tx1 - tx0
        counts = wx * (ty1 - ty0)
        total = int(counts.sum())
        gauss = torch.repeat_interleave(order, counts, output_size=total)
        starts = torch.repeat_interleave(torch.cumsum(counts, 0) - counts, counts, output_size=total)
        local = torch.arange(total, device=device) - starts
        src = torch.repeat_interleave(torch.arange(order.shape[0], device=device), counts, output_size=total)
        wx_i = wx[src]
        tile_x = tx0[src] + local % wx_i.clamp(min=1)
        tile_y = ty0[src] + local // wx_i.clamp(min=1)
        tile_id = tile_y * tiles_x + tile_x
        tile_id, perm = torch.sort(tile_id, stable=True)  # stable: keeps depth order inside a tile
        gauss = gauss[perm]
        per_tile = torch.bincount(tile_id, minlength=tiles_x * tiles_y)
        offsets = torch.zeros(tiles_x * tiles_y + 1, dtype=torch.int64, device=device)
        offsets[1:] = torch.cumsum(per_tile, 0)
    return TileBins(isect_gauss=gauss.to(torch.int32), isect_tile=tile_id, tile_offsets=offsets.to(torch.int32),
                    tiles_x=tiles_x, tiles_y=tiles_y, width=width, height=height)
