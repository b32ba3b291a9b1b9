/* Tile-binned Gaussian compositing for the CPU (forward + backward), float32, OpenMP over tiles.
 *
 * Plain C, no Python or libtorch: called through ctypes on tensor data pointers (see kernel.py).
 * Maths identical to nbs_edge/splat/reference.py (gsplat's conventions):
 *   d = mean2d - pixel centre (+0.5),  sigma = 0.5 (a dx^2 + c dy^2) + b dx dy
 *   alpha = min(0.99, o exp(-sigma)); skipped where sigma < 0 or alpha < 1/255
 *   front to back; a pixel stops *before* the Gaussian that would bring T to <= 1e-4
 *   out = sum_i alpha_i T_i f_i,  T_final = prod_i (1 - alpha_i)
 * Inputs are per Gaussian; intersections (tile, Gaussian) are sorted by tile then depth and tile t
 * owns rows tile_offsets[t] .. tile_offsets[t+1]-1 of isect_gauss.
 *
 * Loops: Gaussian outer, the rows of a tile, then the 16 pixels of a row as one SIMD block (one AVX-512
 * vector, two AVX2 ones, no epilogue), pixel state in channel-major scratch arrays (structure of arrays).
 * Each Gaussian visits only the rows its alpha >= 1/255 ellipse can reach (Reach, computed once per
 * Gaussian per call: a conservative bound, so the result is exactly that of visiting all 256 pixels) and
 * skips rows whose pixels have all finished.
 * The backward walks each tile back to front, reconstructing T by division (T_final and the
 * per-pixel contributor count come from the forward), and writes one gradient row per intersection:
 * [dmean2d (2), dconic (3), dopacity (1), dfeatures (D)]. Per Gaussian and row, `bwd_row` recomputes
 * alpha and T and adds its terms to per-lane sums, reduced in a fixed order at the end (the same result
 * for every SIMD width).
 * With at most BLOCKS_DMAX features, the entry points run the block-vector path (composite_blocks.c) instead:
 * same maths, 4 x 4 pixel blocks outer, state in vector registers. The FisherRF Gram mode is gram.c.
 */
#include "tile.h"

/* ABI: bump NBS_RASTER_ABI whenever an entry point's arguments or a constant below changes.  kernel.py
 * refuses a library whose version or constants differ from the ones it was written for. */
#define NBS_RASTER_ABI 6
const int32_t nbs_raster_abi_version = NBS_RASTER_ABI;
const int32_t nbs_raster_tile = TILE;
const int32_t nbs_raster_row_fixed = ROW_FIXED;
const int32_t nbs_raster_gram_row = GRAM_ROW;
const int32_t nbs_raster_packed_row = PACKED_ROW;
const float nbs_raster_alpha_max = ALPHA_MAX;
const float nbs_raster_alpha_min = ALPHA_MIN;
const float nbs_raster_t_stop = T_STOP;
/* Feature counts up to this run the block-vector path; tests set it to 0 to compare with the Gaussian-outer loops. */
int32_t nbs_raster_blocks_dmax = BLOCKS_DMAX;

int nbs_raster_simd_level(void);

/* Highest instruction set the block-vector path may use (2 AVX-512, 1 AVX2, 0 portable); tests and benchmarks
 * lower it to run the other builds of the same code in one process. */
int32_t nbs_raster_isa_cap = 2;

/* The block-vector path compiled for the best instruction set this CPU has (composite_blocks_*.c), up to the cap. */
static void blocks_functions(BlocksForwardFn *fwd, BlocksBackwardFn *bwd) {
    int level = nbs_raster_simd_level();
    level = level < nbs_raster_isa_cap ? level : nbs_raster_isa_cap;
    *fwd = nbs_blocks_forward_tile_base;
    *bwd = nbs_blocks_backward_tile_base;
#if NBS_CLONES
    if (level >= 2) {
        *fwd = nbs_blocks_forward_tile_v4;
        *bwd = nbs_blocks_backward_tile_v4;
    } else if (level == 1) {
        *fwd = nbs_blocks_forward_tile_avx2;
        *bwd = nbs_blocks_backward_tile_avx2;
    }
#endif
    (void)level;
}


/* ------------------------------------------------------------------------------------ forward */

HOT_CLONES
static void forward_tile(const Scene *s, const Reach *reach, int t, float *acc, float *out_feat, float *out_T,
                         int32_t *out_last) {
    const int D = s->D;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    float T[TPIX], pxl[LANES];
    int32_t active[TPIX], last[TPIX], live[TILE];
    for (int l = 0; l < LANES; ++l) pxl[l] = (float)(x0 + l) + 0.5f;
    int32_t n_active = 0;
    for (int p = 0; p < TPIX; ++p) {
        T[p] = 1.0f;
        last[p] = 0;
        active[p] = (x0 + p % TILE < s->width) && (y0 + p / TILE < s->height);
        n_active += active[p];
    }
    live_rows(active, live);
    memset(acc, 0, sizeof(float) * (size_t)D * TPIX);
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    for (int k = 0; k < count && n_active > 0; ++k) {
        const int32_t gi = s->isect_gauss[start + k];
        const Splat g = load_splat(s, gi);
        int r0, r1;
        if (!reach_rows(&g, &reach[gi], x0, y0, live, &r0, &r1)) continue;
        for (int r = r0; r <= r1; ++r) {
            if (!live[r]) continue;
            const float dy = g.my - ((float)(y0 + r) + 0.5f);
            float *restrict Tr = T + r * TILE;
            int32_t *restrict ar = active + r * TILE, *restrict lr = last + r * TILE;
            float w[LANES];
            int32_t n_stopped = 0, any = 0;
#pragma omp simd reduction(+ : n_stopped) reduction(| : any)
            for (int l = 0; l < LANES; ++l) {
                float dx = g.mx - pxl[l];
                float sigma = 0.5f * (g.a * dx * dx + g.c * dy * dy) + g.b * dx * dy;
                float raw = g.o * fast_expf(-sigma);
                float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
                int32_t ok = ar[l] & (sigma >= 0.0f) & (raw >= ALPHA_MIN); /* == alpha >= ALPHA_MIN */
                float next_T = Tr[l] * (1.0f - alpha);
                int32_t stop = ok & (next_T <= T_STOP);
                int32_t contrib = ok & !stop;
                w[l] = contrib ? alpha * Tr[l] : 0.0f;
                Tr[l] = contrib ? next_T : Tr[l];
                lr[l] = contrib ? k + 1 : lr[l];
                ar[l] = ar[l] & !stop;
                n_stopped += stop;
                any |= contrib;
            }
            if (n_stopped) {
                n_active -= n_stopped;
                live[r] = row_any(ar);
            }
            if (!any) continue;
            for (int d = 0; d < D; ++d) {
                const float fd = g.f[d];
                float *restrict ad = acc + (size_t)d * TPIX + r * TILE;
#pragma omp simd
                for (int l = 0; l < LANES; ++l) ad[l] += w[l] * fd;
            }
        }
    }
    for (int p = 0; p < TPIX; ++p) {
        if (x0 + p % TILE >= s->width || y0 + p / TILE >= s->height) continue;
        int64_t q = pixel_index(s, t, p);
        out_T[q] = T[p];
        out_last[q] = last[p];
        for (int d = 0; d < D; ++d) out_feat[q * D + d] = acc[(size_t)d * TPIX + p];
    }
}

int nbs_raster_forward(int N, int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                       const int32_t *isect_gauss, const float *means2d, const float *conics,
                       const float *opacities, const float *features, int D, float *out_feat, float *out_T,
                       int32_t *out_last, float *packed_out, int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, D, tile_offsets, isect_gauss,
                     means2d, conics, opacities, features};
    const int n_tiles = tiles_x * tiles_y;
    Reach *reach = reach_table(&s, N, num_threads);
    if (reach == NULL) return 1;
    const int blocks_path = D <= nbs_raster_blocks_dmax && D <= BLOCKS_DMAX;
    BlocksForwardFn blocks_forward;
    BlocksBackwardFn blocks_backward;
    blocks_functions(&blocks_forward, &blocks_backward);
    float *packed = blocks_path ? nbs_blocks_pack(&s, reach, packed_out, num_threads) : NULL;
    if (blocks_path && packed == NULL) {
        free(reach);
        return 1;
    }
    int failed = 0;
#pragma omp parallel NBS_THREADS(num_threads)
    {
        float *acc = (float *)nbs_aligned_alloc(sizeof(float) * (size_t)(D > 0 ? D : 1) * TPIX);
        BlockScratch bs = {0};
        bs.packed = packed;
        if (acc == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (!blocks_path) {
                    forward_tile(&s, reach, t, acc, out_feat, out_T, out_last);
                } else if (blocks_forward(&s, reach, t, &bs, out_feat, out_T, out_last)) {
#pragma omp atomic write
                    failed = 1;
                }
            }
        }
        free(acc);
        nbs_blocks_free(&bs);
    }
    free(reach);
    if (packed != packed_out) free(packed);
    return failed;
}

/* ----------------------------------------------------------------------------------- backward */

typedef struct {
    float T[TPIX], ga_tf[TPIX]; /* T (stepped back to front), dL/d(alpha_out) * T_final */
    int32_t last[TPIX];
    float *g_feat; /* [D][TPIX] dL/d(out feature) */
    float *after;  /* [D][TPIX] sum_{j behind} w_j f_j */
    float *g_f;    /* [D][LANES] lane sums of the feature gradients of one Gaussian */
} TileState;

/* One Gaussian (slot k) over one row r: recompute alpha, step T back, and add the row's terms to the lane sums
 * s6 (mean2d x, y, conic a, b, c, opacity) and st->g_f. Returns 0 (touching nothing) when no pixel of the row
 * saw this Gaussian in the forward. */
NBS_INLINE int bwd_row(const Scene *s, TileState *st, const Splat *g, int k, int r, const float *pxl, float dy,
                          float (*s6)[LANES]) {
    const int D = s->D;
    const float mx = g->mx, ca = g->a, cb = g->b, cc = g->c, o = g->o;
    float *restrict T = st->T + r * TILE;
    const float *restrict ga_tf = st->ga_tf + r * TILE;
    const int32_t *restrict last = st->last + r * TILE;
    float w[LANES], t_i[LANES], ra[LANES], v_alpha[LANES], vis_o[LANES], vis[LANES], dxs[LANES];
    int32_t any = 0;
#pragma omp simd reduction(| : any)
    for (int l = 0; l < LANES; ++l) {
        float dx = mx - pxl[l];
        float sigma = 0.5f * (ca * dx * dx + cc * dy * dy) + cb * dx * dy;
        float e = fast_expf(-sigma);
        float raw = o * e;
        float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
        int32_t ok = (k < last[l]) & (sigma >= 0.0f) & (raw >= ALPHA_MIN); /* == alpha >= ALPHA_MIN */
        /* masks as 0/1 factors: ternaries here let GCC sink work into branches and stop vectorising */
        float m_ok = ok ? 1.0f : 0.0f;
        float m_free = (ok & (raw <= ALPHA_MAX)) ? 1.0f : 0.0f;
        float a = m_ok * alpha;
        float rr = 1.0f / (1.0f - a);
        float ti = T[l] * rr;
        T[l] = ti; /* exact no-op where the pair did not contribute (a = 0, rr = 1) */
        w[l] = a * ti;
        t_i[l] = m_ok * ti;
        ra[l] = m_ok * rr;
        v_alpha[l] = m_ok * rr * ga_tf[l]; /* d(1 - T_final)/dalpha = T_final / (1 - alpha) */
        vis_o[l] = m_free * raw;
        vis[l] = m_free * e;
        dxs[l] = dx;
        any |= ok;
    }
    if (!any) return 0;
    for (int d = 0; d < D; ++d) {
        const float fd = g->f[d];
        const float *restrict gf = st->g_feat + (size_t)d * TPIX + r * TILE;
        float *restrict af = st->after + (size_t)d * TPIX + r * TILE;
        float *restrict sf = st->g_f + (size_t)d * LANES;
#pragma omp simd
        for (int l = 0; l < LANES; ++l) {
            v_alpha[l] += (fd * t_i[l] - af[l] * ra[l]) * gf[l];
            sf[l] += w[l] * gf[l];
            af[l] += w[l] * fd;
        }
    }
#pragma omp simd
    for (int l = 0; l < LANES; ++l) { /* through alpha = o exp(-sigma(mean2d, conic)) */
        float v_sigma = -vis_o[l] * v_alpha[l];
        float dx = dxs[l];
        s6[0][l] += (ca * dx + cb * dy) * v_sigma;
        s6[1][l] += (cb * dx + cc * dy) * v_sigma;
        s6[2][l] += 0.5f * dx * dx * v_sigma;
        s6[3][l] += dx * dy * v_sigma;
        s6[4][l] += 0.5f * dy * dy * v_sigma;
        s6[5][l] += vis[l] * v_alpha[l];
    }
    return 1;
}

HOT_CLONES
static void backward_tile(const Scene *s, const Reach *reach, int t, TileState *st, const float *out_T,
                          const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows) {
    const int D = s->D;
    const int row_len = ROW_FIXED + D;
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    if (count == 0) return;
    float pxl[LANES];
    for (int l = 0; l < LANES; ++l) pxl[l] = (float)(x0 + l) + 0.5f;
    int k_max = 0;
    for (int p = 0; p < TPIX; ++p) {
        if (x0 + p % TILE < s->width && y0 + p / TILE < s->height) {
            int64_t q = pixel_index(s, t, p);
            st->T[p] = out_T[q];
            st->ga_tf[p] = grad_alpha[q] * out_T[q];
            st->last[p] = out_last[q];
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = grad_feat[q * D + d];
        } else {
            st->T[p] = 1.0f;
            st->ga_tf[p] = 0.0f;
            st->last[p] = 0;
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = 0.0f;
        }
        k_max = st->last[p] > k_max ? st->last[p] : k_max;
    }
    memset(st->after, 0, sizeof(float) * (size_t)D * TPIX);
    /* rows past the last contributor of every pixel get zero gradient */
    memset(g_rows + (int64_t)(start + k_max) * row_len, 0, sizeof(float) * (size_t)(count - k_max) * row_len);
    int32_t row_last[TILE], live[TILE];
    for (int r = 0; r < TILE; ++r) {
        row_last[r] = 0;
        for (int l = 0; l < LANES; ++l) row_last[r] = st->last[r * TILE + l] > row_last[r] ? st->last[r * TILE + l]
                                                                                             : row_last[r];
    }
    for (int k = k_max - 1; k >= 0; --k) {
        for (int r = 0; r < TILE; ++r) live[r] = k < row_last[r]; /* rows whose pixels all ended before k */
        const int32_t gi = s->isect_gauss[start + k];
        const Splat g = load_splat(s, gi);
        float *row = g_rows + (int64_t)(start + k) * row_len;
        int r0, r1, any = 0;
        if (reach_rows(&g, &reach[gi], x0, y0, live, &r0, &r1)) {
            float s6[ROW_FIXED][LANES];
            memset(s6, 0, sizeof(s6));
            memset(st->g_f, 0, sizeof(float) * (size_t)D * LANES);
            for (int r = r0; r <= r1; ++r)
                if (live[r]) any |= bwd_row(s, st, &g, k, r, pxl, g.my - ((float)(y0 + r) + 0.5f), s6);
            if (any) {
                for (int j = 0; j < ROW_FIXED; ++j) row[j] = lane_total(s6[j]);
                for (int d = 0; d < D; ++d) row[ROW_FIXED + d] = lane_total(st->g_f + (size_t)d * LANES);
            }
        }
        if (!any) memset(row, 0, sizeof(float) * (size_t)row_len);
    }
}

int nbs_raster_backward(int N, int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                        const int32_t *isect_gauss, const float *means2d, const float *conics,
                        const float *opacities, const float *features, int D, const float *out_T,
                        const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows,
                        const float *packed_in, int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, D, tile_offsets, isect_gauss,
                     means2d, conics, opacities, features};
    const int n_tiles = tiles_x * tiles_y;
    const int blocks_path = D <= nbs_raster_blocks_dmax && D <= BLOCKS_DMAX;
    /* the block path reads only the forward's packed records when given them (no Reach table, no packing) */
    Reach *reach = blocks_path && packed_in != NULL ? NULL : reach_table(&s, N, num_threads);
    if (reach == NULL && !(blocks_path && packed_in != NULL)) return 1;
    BlocksForwardFn blocks_forward;
    BlocksBackwardFn blocks_backward;
    blocks_functions(&blocks_forward, &blocks_backward);
    float *own = blocks_path && packed_in == NULL ? nbs_blocks_pack(&s, reach, NULL, num_threads) : NULL;
    const float *packed = packed_in != NULL ? packed_in : own;
    if (blocks_path && packed == NULL) {
        free(reach);
        return 1;
    }
    int failed = 0;
#pragma omp parallel NBS_THREADS(num_threads)
    {
        BlockScratch bs = {0};
        bs.packed = packed;
        size_t plane = sizeof(float) * (size_t)(D > 0 ? D : 1) * TPIX;
        TileState *st = (TileState *)nbs_aligned_alloc(sizeof(TileState));
        float *g_feat = (float *)nbs_aligned_alloc(plane);
        float *after = (float *)nbs_aligned_alloc(plane);
        float *g_f = (float *)nbs_aligned_alloc(sizeof(float) * (size_t)(D > 0 ? D : 1) * LANES);
        if (st == NULL || g_feat == NULL || after == NULL || g_f == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
            st->g_feat = g_feat;
            st->after = after;
            st->g_f = g_f;
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (!blocks_path) {
                    backward_tile(&s, reach, t, st, out_T, out_last, grad_feat, grad_alpha, g_rows);
                } else if (blocks_backward(&s, reach, t, &bs, out_T, out_last, grad_feat, grad_alpha, g_rows)) {
#pragma omp atomic write
                    failed = 1;
                }
            }
        }
        nbs_blocks_free(&bs);
        free(st);
        free(g_feat);
        free(after);
        free(g_f);
    }
    free(reach);
    free(own);
    return failed;
}

/* The clone of the HOT_CLONES functions the loader picked: 2 = x86-64-v4 (AVX-512), 1 = AVX2, 0 = portable. */
int nbs_raster_simd_level(void) {
#if NBS_CLONES
    __builtin_cpu_init();
    if (__builtin_cpu_supports("x86-64-v4")) return 2;
    if (__builtin_cpu_supports("avx2")) return 1;
#endif
    return 0;
}

/* Pair evaluations the block-vector path is given for these bins: 16 per (block, Gaussian) list entry (the
 * forward stops a block early once its pixels are saturated, so it evaluates at most this many). */
int64_t nbs_raster_block_pairs(int N, int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                               const int32_t *isect_gauss, const float *means2d, const float *conics,
                               const float *opacities, int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, 0, tile_offsets, isect_gauss, means2d, conics, opacities, NULL};
    Reach *reach = reach_table(&s, N, num_threads);
    if (reach == NULL) return -1;
    int64_t pairs = 0;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(dynamic, 1) reduction(+ : pairs)
    for (int t = 0; t < tiles_x * tiles_y; ++t) {
        const int x0 = (t % tiles_x) * TILE, y0 = (t / tiles_x) * TILE;
        for (int k = tile_offsets[t]; k < tile_offsets[t + 1]; ++k) {
            int r0, r1, c0, c1;
            if (reach_box(&reach[isect_gauss[k]], x0, y0, &r0, &r1, &c0, &c1))
                pairs += (int64_t)(c1 / 4 - c0 / 4 + 1) * (r1 / 4 - r0 / 4 + 1) * BLOCK_LANES;
        }
    }
    free(reach);
    return pairs;
}

/* The ceiling loop (composite_blocks.c) of the instruction set the block path runs; returns its pair count. */
int64_t nbs_raster_fma_ceiling(int iters, int num_threads) {
    int level = nbs_raster_simd_level();
    level = level < nbs_raster_isa_cap ? level : nbs_raster_isa_cap;
#if NBS_CLONES
    if (level >= 2) return nbs_blocks_ceiling_v4(iters, num_threads);
    if (level == 1) return nbs_blocks_ceiling_avx2(iters, num_threads);
#endif
    (void)level;
    return nbs_blocks_ceiling_base(iters, num_threads);
}

int nbs_raster_openmp_threads(void) {
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 1;
#endif
}
