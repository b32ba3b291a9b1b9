"""Tile binning: one (tile, Gaussian) intersection per tile a Gaussian's footprint rectangle touches,
sorted by tile then depth. Vectorised (repeat_interleave + sort), no Python loop; the reference of the
native binning (``csrc/binning.c``, same result bit for bit)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

TILE_SIZE = 16


@dataclass
class TileBins:
    """Intersections sorted by (tile id, depth); tile t owns rows tile_offsets[t]:tile_offsets[t+1]."""

    isect_gauss: Tensor  # [M] int32 Gaussian index of each intersection
    isect_tile: Tensor  # [M] int32 tile id (row-major, tiles_x per row)
    tile_offsets: Tensor  # [tiles_y * tiles_x + 1] int32
    tiles_x: int
    tiles_y: int
    width: int
    height: int
    # the transpose, from the native binning only: Gaussian g owns rows gauss_rows[gauss_offsets[g]:gauss_offsets[g+1]]
    gauss_offsets: Tensor | None = None  # [N + 1] int32
    gauss_rows: Tensor | None = None  # [M] int32

    @property
    def num_intersections(self) -> int:
        return int(self.isect_gauss.shape[0])


def tile_grid(width: int, height: int, tile: int = TILE_SIZE) -> tuple[int, int]:
    return (width + tile - 1) // tile, (height + tile - 1) // tile


def bin_gaussians(means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int,
                  tile: int = TILE_SIZE, extents: Tensor | None = None) -> TileBins:
    """means2d [N,2], radii [N] int (0 = culled), depths [N], extents [N, 2] footprint half-widths in px
    (None: the square of half-width radii) -> TileBins (no gradients)."""
    tiles_x, tiles_y = tile_grid(width, height, tile)
    device = means2d.device
    with torch.no_grad():
        vis = torch.nonzero(radii > 0).squeeze(1)
        order = vis[torch.argsort(depths[vis], stable=True)]  # front to back
        m = means2d[order].float()
        e = (radii[order].float()[:, None].expand(-1, 2) if extents is None else extents[order].float())
        tx0 = torch.clamp(torch.floor((m[:, 0] - e[:, 0]) / tile), 0, tiles_x)
        tx1 = torch.clamp(torch.floor((m[:, 0] + e[:, 0]) / tile + 1), 0, tiles_x)
        ty0 = torch.clamp(torch.floor((m[:, 1] - e[:, 1]) / tile), 0, tiles_y)
        ty1 = torch.clamp(torch.floor((m[:, 1] + e[:, 1]) / tile + 1), 0, tiles_y)
        wx = tx1 - tx0
        counts = (wx * (ty1 - ty0)).to(torch.int32)
        total = int(counts.sum())
        src = torch.repeat_interleave(torch.arange(order.shape[0], device=device, dtype=torch.int32), counts,
                                      output_size=total).long()  # which Gaussian (depth rank) each row is
        starts = (torch.cumsum(counts, 0) - counts)[src]
        local = (torch.arange(total, device=device, dtype=torch.int32) - starts).float()
        wx_i = wx[src].clamp(min=1)
        # row-major walk over the Gaussian's tile rectangle; float division is exact for these small integers
        ly = torch.floor((local + 0.5) / wx_i)
        lx = local - ly * wx_i
        tile_id = ((ty0[src] + ly) * tiles_x + (tx0[src] + lx)).to(torch.int32)
        tile_id, perm = torch.sort(tile_id, stable=True)  # int32 sort is fast; stable keeps depth order
        gauss = order[src[perm]]
        per_tile = torch.bincount(tile_id, minlength=tiles_x * tiles_y)
        offsets = torch.zeros(tiles_x * tiles_y + 1, dtype=torch.int32, device=device)
        offsets[1:] = torch.cumsum(per_tile, 0)
    return TileBins(isect_gauss=gauss.to(torch.int32), isect_tile=tile_id, tile_offsets=offsets,
                    tiles_x=tiles_x, tiles_y=tiles_y, width=width, height=height)
