"""Pure-torch tiled compositing: the oracle for the C kernel and its fallback. Identical maths:

    sigma = 0.5 (a dx^2 + c dy^2) + b dx dy,  d = mean2d - pixel centre (+0.5)
    alpha = min(0.99, o exp(-sigma)), skipped where sigma < 0 or alpha < 1/255
    front to back; a pixel stops before the Gaussian that would bring T to <= 1e-4
    out = sum_i alpha_i T_i f_i,  T_final = prod (1 - alpha_i)

Differentiable by autograd (works in float64 for gradcheck). Tiles are processed in chunks padded to
the longest tile of the chunk, so memory stays bounded.
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.splat.binning import TILE_SIZE, TileBins

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_STOP = 1e-4
CHUNK_ELEMENTS = 1 << 22  # tile-chunk size bound: tiles * longest tile * 256


def tile_pixel_centres(bins: TileBins, tiles: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """tiles [T] -> pixel x, y centres [T, 256] and flat pixel index [T, 256] (-1 outside the image)."""
    local = torch.arange(TILE_SIZE * TILE_SIZE, device=tiles.device)
    lx, ly = local % TILE_SIZE, local // TILE_SIZE
    px = (tiles % bins.tiles_x)[:, None] * TILE_SIZE + lx[None]
    py = (tiles // bins.tiles_x)[:, None] * TILE_SIZE + ly[None]
    inside = (px < bins.width) & (py < bins.height)
    flat = torch.where(inside, py * bins.width + px, torch.full_like(px, -1))
    return px.to(dtype) + 0.5, py.to(dtype) + 0.5, flat


def composite_reference(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                        bins: TileBins) -> tuple[Tensor, Tensor]:
    """means2d [N,2], conics [N,3], opacities [N], features [N,D] -> (out [H,W,D], alpha [H,W])."""
    H, W, D = bins.height, bins.width, features.shape[1]
    dtype = features.dtype
    out = features.new_zeros(H * W, D)
    t_final = features.new_ones(H * W)
    offsets = bins.tile_offsets.long()
    counts = offsets[1:] - offsets[:-1]
    tiles = torch.nonzero(counts > 0).squeeze(1)
    if tiles.numel() > 0:
        tiles = tiles[torch.argsort(counts[tiles], stable=True)]  # similar lengths share a chunk
        for chunk, k_max in _chunks(tiles, counts[tiles].tolist()):
            o, t = _composite_tiles(means2d, conics, opacities, features, bins, chunk, offsets, counts, k_max)
            _, _, flat = tile_pixel_centres(bins, chunk, dtype)
            flat = flat.reshape(-1)
            keep = flat >= 0
            out = out.index_put((flat[keep],), o.reshape(-1, D)[keep])
            t_final = t_final.index_put((flat[keep],), t.reshape(-1)[keep])
    return out.reshape(H, W, D), (1.0 - t_final).reshape(H, W)


def _chunks(tiles: Tensor, lengths: list[int]) -> list[tuple[Tensor, int]]:
    """Split tiles (sorted by ascending length) into runs of at most CHUNK_ELEMENTS padded elements."""
    chunks, start = [], 0
    for end in range(1, len(lengths) + 1):
        if end == len(lengths) or (end - start + 1) * lengths[end] * 256 > CHUNK_ELEMENTS:
            chunks.append((tiles[start:end], lengths[end - 1]))
            start = end
    return chunks


def _composite_tiles(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor, bins: TileBins,
                     chunk: Tensor, offsets: Tensor, counts: Tensor, k_max: int) -> tuple[Tensor, Tensor]:
    """Composite the tiles ``chunk`` [T] -> (out [T, 256, D], T_final [T, 256])."""
    slot = torch.arange(k_max, device=chunk.device)
    valid_slot = slot[None] < counts[chunk][:, None]  # [T, K]
    rows = torch.where(valid_slot, offsets[chunk][:, None] + slot[None], torch.zeros_like(slot[None]))
    g = bins.isect_gauss.long()[rows]  # [T, K]
    px, py, flat = tile_pixel_centres(bins, chunk, features.dtype)  # [T, 256]
    m, q, op = means2d[g], conics[g], opacities[g]  # [T, K, 2], [T, K, 3], [T, K]
    dx = m[..., 0:1] - px[:, None, :]  # [T, K, 256]
    dy = m[..., 1:2] - py[:, None, :]
    sigma = 0.5 * (q[..., 0:1] * dx * dx + q[..., 2:3] * dy * dy) + q[..., 1:2] * dx * dy
    alpha = torch.clamp(op[..., None] * torch.exp(-sigma), max=ALPHA_MAX)
    ok = (sigma >= 0) & (alpha >= ALPHA_MIN) & valid_slot[..., None] & (flat >= 0)[:, None, :]
    with torch.no_grad():
        a_ok = torch.where(ok, alpha, torch.zeros_like(alpha))
        t_incl = torch.cumprod(1.0 - a_ok, dim=1)
        include = ok & (t_incl > T_STOP)
    a = torch.where(include, alpha, torch.zeros_like(alpha))
    trans = torch.cumprod(1.0 - a, dim=1)  # T after each Gaussian
    t_before = torch.cat((torch.ones_like(trans[:, :1]), trans[:, :-1]), dim=1)
    w = a * t_before  # [T, K, 256]
    out = torch.einsum("tkp,tkd->tpd", w, features[g])
    return out, trans[:, -1]
