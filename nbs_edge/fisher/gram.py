"""Per-Gaussian Gram matrices of one view's per-pixel derivatives (FISHERRF.md "Closed forms").

Screen-space parameters per Gaussian: s = (mean2d x, mean2d y, conic a, conic b, conic c, opacity)
and, for depth, its camera z. For every pixel p that Gaussian i reaches,

    dC_pk/ds_i = dC_pk/dalpha_ip * q_ip,   q_ip = dalpha_ip/ds_i,   dD_p/dz_i = w_ip

so one view's exact Gauss-Newton diagonal in s-space needs only the Grams

    rgb   [N, 6, 6] = sum_p u_ip q q^T,  u = sum_k (dC_pk/dalpha)^2 (per_channel) or (sum_k dC_pk/dalpha)^2
    depth [N, 7, 7] = sum_p g g^T,        g = (dD_p/dalpha q, w_ip)
    w2    [N]       = sum_p w_ip^2        (colour coefficients: dC_pk/dc_ik = w_ip)

The depth output D_p is the alpha-normalised depth D_p / A_p that the trainer supervises (``normalized``,
A_p = 1 - T_final, 0 where A_p <= 1e-6): dD_n/dalpha = (T_i z - (after_z + T_final D_n) / (1 - alpha)) / A
and dD_n/dz = w / A; or the expected depth sum_i w_i z_i itself (``expected``).

``gram_torch`` computes them with the reference rasterizer's exact tiling, masks and cut-offs (so it
matches autograd through ``backend="reference"``); a compiled Gram mode of the kernel returns the
same ``GramStats`` from the same arguments and plugs in behind ``hessian.exact_hessian``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.binning import TileBins
from nbs_edge.splat.reference import ALPHA_MAX, ALPHA_MIN, T_STOP, tile_pixel_centres
from nbs_edge.splat.types import GramStats

__all__ = ["DEPTH_TARGETS", "VARIANTS", "GramStats", "gram_torch"]

VARIANTS = ("per_channel", "channel_sum")
DEPTH_TARGETS = ("normalized", "expected")
DEPTH_ALPHA_EPS = 1e-6  # rasterize.ALPHA_EPS: depth_normalized is 0 (and constant) below it
CHUNK_ELEMENTS = 1 << 20  # bound on tiles * longest tile * 256 per chunk
TILE_PIXELS = 256


def _chunks(tiles: Tensor, lengths: list[int], bound: int) -> list[tuple[Tensor, int]]:
    """Tiles sorted by ascending length -> runs whose padded size (count * longest * 256) stays <= bound."""
    chunks, start = [], 0
    for end in range(1, len(lengths) + 1):
        if end == len(lengths) or (end - start + 1) * lengths[end] * 256 > bound:
            chunks.append((tiles[start:end], lengths[end - 1]))
            start = end
    return chunks


def gram_torch(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor,
               bins: TileBins, background: Tensor | None = None, variant: str = "per_channel",
               depth_target: str = "normalized") -> GramStats:
    """means2d [N,2], conics [N,3], opacities [N], colors [N,C], depths [N], bins -> GramStats (no autograd)."""
    if variant not in VARIANTS:
        raise DataError(f"gram: variant must be one of {VARIANTS}, got {variant!r}")
    if depth_target not in DEPTH_TARGETS:
        raise DataError(f"gram: depth_target must be one of {DEPTH_TARGETS}, got {depth_target!r}")
    N, C = colors.shape
    dtype = colors.dtype
    bg = colors.new_zeros(C) if background is None else background.to(colors)
    out = GramStats(rgb=colors.new_zeros(N, 6, 6), depth=colors.new_zeros(N, 7, 7), w2=colors.new_zeros(N))
    offsets = bins.tile_offsets.long()
    counts = offsets[1:] - offsets[:-1]
    tiles = torch.nonzero(counts > 0).squeeze(1)
    if tiles.numel() == 0:
        return out
    tiles = tiles[torch.argsort(counts[tiles], stable=True)]
    features = torch.cat([colors, depths[:, None].to(dtype)], dim=1)  # [N, C + 1]
    bg_f = torch.cat([bg, bg.new_zeros(1)])
    with torch.no_grad():
        for chunk, k_max in _chunks(tiles, counts[tiles].tolist(), CHUNK_ELEMENTS):
            _accumulate_tiles(out, means2d, conics, opacities, features, bg_f, bins, chunk, offsets, counts,
                              k_max, variant, depth_target == "normalized")
    return out


def _accumulate_tiles(out: GramStats, means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                      bg_f: Tensor, bins: TileBins, chunk: Tensor, offsets: Tensor, counts: Tensor, k_max: int,
                      variant: str, depth_normalized: bool) -> None:
    """Add the Grams of the tiles ``chunk`` [T] (slots K = k_max, pixels P = 256) into ``out``."""
    dtype = features.dtype
    slot = torch.arange(k_max, device=chunk.device)
    valid_slot = slot[None] < counts[chunk][:, None]  # [T, K]
    rows = torch.where(valid_slot, offsets[chunk][:, None] + slot[None], torch.zeros_like(slot[None]))
    g = bins.isect_gauss.long()[rows]  # [T, K]
    px, py, flat = tile_pixel_centres(bins, chunk, dtype)  # [T, P]
    m, q, op = means2d[g].to(dtype), conics[g].to(dtype), opacities[g].to(dtype)
    dx = m[..., 0:1] - px[:, None, :]  # [T, K, P]
    dy = m[..., 1:2] - py[:, None, :]
    sigma = 0.5 * (q[..., 0:1] * dx * dx + q[..., 2:3] * dy * dy) + q[..., 1:2] * dx * dy
    e = torch.exp(-sigma)
    raw = op[..., None] * e
    alpha = torch.clamp(raw, max=ALPHA_MAX)
    ok = (sigma >= 0) & (alpha >= ALPHA_MIN) & valid_slot[..., None] & (flat >= 0)[:, None, :]
    a_ok = torch.where(ok, alpha, torch.zeros_like(alpha))
    include = ok & (torch.cumprod(1.0 - a_ok, dim=1) > T_STOP)
    a = torch.where(include, alpha, torch.zeros_like(alpha))
    trans = torch.cumprod(1.0 - a, dim=1)
    t_before = torch.cat((torch.ones_like(trans[:, :1]), trans[:, :-1]), dim=1)
    w = a * t_before  # [T, K, P]
    t_final = trans[:, -1]  # [T, P]
    coverage = 1.0 - t_final
    inv_cov = torch.where(coverage > DEPTH_ALPHA_EPS, 1.0 / coverage.clamp_min(DEPTH_ALPHA_EPS),
                          torch.zeros_like(coverage))  # [T, P]
    depth_n = torch.einsum("tkp,tk->tp", w, features[g][..., -1]) * inv_cov  # D / A per pixel

    # from here on only the (tile, pixel, slot) entries that contribute, in (tile, pixel, slot) order so
    # that each pixel's Gaussians are contiguous and front to back
    t_i, p_i, k_i = torch.nonzero(include.permute(0, 2, 1), as_tuple=True)
    if t_i.numel() == 0:
        return
    gi = g[t_i, k_i]  # [M] Gaussian of each entry
    w_n, a_n, tb_n = w[t_i, k_i, p_i], a[t_i, k_i, p_i], t_before[t_i, k_i, p_i]
    f_n = features[gi]  # [M, D]
    # float64: one running sum over every pixel of the chunk, differenced per pixel, must not cancel
    csum = torch.cumsum((w_n[:, None] * f_n).double(), dim=0)
    pix = t_i * (TILE_PIXELS + 1) + p_i
    last = torch.ones_like(pix, dtype=torch.bool)
    last[:-1] = pix[1:] != pix[:-1]  # last entry of each pixel
    first = torch.ones_like(last)
    first[1:] = last[:-1]
    seg = torch.cumsum(first.long(), dim=0) - 1  # pixel of each entry
    after = (csum[last][seg] - csum).to(dtype)  # sum_{j > i} w_j f_j within the pixel
    tf_n = t_final[t_i, p_i]
    bg_n = bg_f[None].expand(len(gi), -1)
    if depth_normalized:  # the depth column's "background" is D_n, and the whole column is scaled by 1 / A
        bg_n = torch.cat([bg_n[:, :-1], depth_n[t_i, p_i][:, None]], dim=1)
    d_alpha = tb_n[:, None] * f_n - (after + tf_n[:, None] * bg_n) / (1.0 - a_n)[:, None]  # [M, D]
    w_depth = w_n
    if depth_normalized:
        ia_n = inv_cov[t_i, p_i]
        d_alpha = torch.cat([d_alpha[:, :-1], d_alpha[:, -1:] * ia_n[:, None]], dim=1)
        w_depth = w_n * ia_n

    q_n = q[t_i, k_i]  # [M, 3]
    dx_n, dy_n = dx[t_i, k_i, p_i], dy[t_i, k_i, p_i]
    live = raw[t_i, k_i, p_i] <= ALPHA_MAX  # the 0.99 clamp has zero derivative
    ds = -torch.where(live, a_n, torch.zeros_like(a_n))  # dalpha / dsigma
    qv = torch.stack((ds * (q_n[:, 0] * dx_n + q_n[:, 1] * dy_n), ds * (q_n[:, 2] * dy_n + q_n[:, 1] * dx_n),
                      ds * 0.5 * dx_n * dx_n, ds * dx_n * dy_n, ds * 0.5 * dy_n * dy_n,
                      torch.where(live, e[t_i, k_i, p_i], torch.zeros_like(a_n))), dim=-1)  # [M, 6]

    dc = d_alpha[:, :-1]  # [M, C]
    u = (dc * dc).sum(-1) if variant == "per_channel" else dc.sum(-1) ** 2
    v = torch.sqrt(u)[:, None] * qv  # u >= 0: sum_p u q q^T = sum_p v v^T
    gd = torch.cat((d_alpha[:, -1:] * qv, w_depth[:, None]), dim=-1)  # [M, 7]
    out.rgb.index_add_(0, gi, v[:, :, None] * v[:, None, :])
    out.depth.index_add_(0, gi, gd[:, :, None] * gd[:, None, :])
    out.w2.index_add_(0, gi, w_n * w_n)
