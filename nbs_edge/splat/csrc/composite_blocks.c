/* Block-vector compositing (forward and backward) for at most BLOCKS_DMAX features: the maths of raster.c's
 * Gaussian-outer loops (the forward's outputs bit for bit; gradients summed in another order), with the loops
 * turned around so that the state of a pixel block lives in vector registers.
 *
 * A tile's 256 pixels form 16 blocks of 4 x 4; a block is one vector `vf` of 16 lanes (GCC vector extensions:
 * one AVX-512 register, two AVX2 ones, four SSE ones).  Per call one record per intersection is packed in
 * intersection order (its Gaussian's screen parameters, features zero padded to BLOCKS_DMAX, Reach), so the
 * tile loops read sequentially; per tile, for each block, the Gaussians whose Reach box touches it are listed
 * in depth order.  The forward walks each block's list front to back with T, the feature sums and the
 * contributor count in registers.  The backward walks the lists back to front in chunks of KCHUNK Gaussians
 * (each block's T and "behind" sums are kept between chunks) and adds each Gaussian's per-lane gradient terms
 * into a chunk buffer, reduced in a fixed lane order into its intersection row (the same for every SIMD width).
 *
 * Compiled once per instruction set: composite_blocks_{v4,avx2,base}.c include this file under a
 * `#pragma GCC target` and define BLOCKS_ISA (target_clones does not fit here: GCC 12 lowers the generic
 * vectors of a cloned function for the default target, lane by lane); raster.c dispatches at run time.
 */
#ifndef BLOCKS_ISA
#error "compile composite_blocks_{v4,avx2,base}.c, which include this file"
#endif
#include "tile.h"
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

/* vectors wider than the default clone's registers are only passed between always-inline helpers */
#pragma GCC diagnostic ignored "-Wpsabi"

#define BLOCKS_CAT2(a, b) a##_##b
#define BLOCKS_CAT(a, b) BLOCKS_CAT2(a, b)
#define BLOCKS_NAME(name) BLOCKS_CAT(name, BLOCKS_ISA)

#define KCHUNK 256
#define PAR PACKED_ROW /* packed per intersection: mx, my, a, b, c, o, features (8), Reach (x_lo, x_hi, y_lo, y_hi, kind), pad */
#define REACH_AT (6 + BLOCKS_DMAX)
#define NSUM (ROW_FIXED + BLOCKS_DMAX)
#define BSIDE 4               /* block side */
#define NBLOCKS (TILE / BSIDE) * (TILE / BSIDE)

typedef float vf __attribute__((vector_size(4 * BLOCK_LANES)));
typedef int32_t vi __attribute__((vector_size(4 * BLOCK_LANES)));

NBS_INLINE vf vsel(vi m, vf a, vf b) { return (vf)(((vi)a & m) | ((vi)b & ~m)); }
NBS_INLINE vi vseli(vi m, vi a, vi b) { return (a & m) | (b & ~m); }

NBS_INLINE int vany(vi m) {
    int32_t l[BLOCK_LANES];
    memcpy(l, &m, sizeof l);
    int32_t a = 0;
    for (int i = 0; i < BLOCK_LANES; ++i) a |= l[i];
    return a != 0;
}

NBS_INLINE float vtotal(vf v) {
    float l[BLOCK_LANES];
    memcpy(l, &v, sizeof l);
    return lane_total(l);
}

/* Comparisons as integer compares of the float bits (GCC 12 scalarises some float vector compares whose mask
 * meets integer masks): for x >= 0 and finite, x < y <=> bits(x) < bits(y); x + 0 turns -0 into +0. */
NBS_INLINE vi vbits(vf x) { return (vi)x; }
NBS_INLINE vi negative(vf x) { return vbits(x + 0.0f) < 0; }
NBS_INLINE vi nonneg_ge(vf x, float y) { return vbits(x) >= vbits((vf){} + y); }
NBS_INLINE vi nonneg_le(vf x, float y) { return vbits(x) <= vbits((vf){} + y); }

/* fast_expf (tile.h), the same operations on a vector */
NBS_INLINE vf vexp(vf x) {
    x = vsel(x < -40.0f, (vf){} - 40.0f, x);
    x = vsel(x > 40.0f, (vf){} + 40.0f, x);
    vf n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
    vf r = x - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    vf y = (vf){} + 1.9875691500e-4f;
    y = y * r + 1.3981999507e-3f;
    y = y * r + 8.3334519073e-3f;
    y = y * r + 4.1665795894e-2f;
    y = y * r + 1.6666665459e-1f;
    y = y * r + 5.0000001201e-1f;
    y = y * (r * r) + r + 1.0f;
    vi e = (__builtin_convertvector(n, vi) + 127) << 23;
    return y * (vf)e;
}

#ifdef BLOCKS_SHARED /* once, in the base variant */
/* [M][PAR] per intersection, in intersection order: its Gaussian's screen parameters, features (zero padded)
 * and Reach, so that the tile loops read their records sequentially; written into `into` ([M][PAR], the caller's)
 * or, when that is NULL, a new block (free() it); NULL when out of memory. */
float *nbs_blocks_pack(const Scene *s, const Reach *reach, float *into, int num_threads) {
    const int64_t M = s->tile_offsets[s->tiles_x * s->tiles_y];
    float *packed = into != NULL ? into : (float *)malloc(sizeof(float) * (size_t)(M > 0 ? M : 1) * PAR);
    if (packed == NULL) return NULL;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int64_t i = 0; i < M; ++i) {
        const int32_t g = s->isect_gauss[i];
        const Splat sp = load_splat(s, g);
        const Reach *re = &reach[g];
        float *P = packed + (size_t)i * PAR;
        P[0] = sp.mx;
        P[1] = sp.my;
        P[2] = sp.a;
        P[3] = sp.b;
        P[4] = sp.c;
        P[5] = sp.o;
        for (int d = 0; d < BLOCKS_DMAX; ++d) P[6 + d] = d < s->D ? sp.f[d] : 0.0f;
        P[REACH_AT] = re->x_lo;
        P[REACH_AT + 1] = re->x_hi;
        P[REACH_AT + 2] = re->y_lo;
        P[REACH_AT + 3] = re->y_hi;
        P[REACH_AT + 4] = (float)re->kind;
        P[REACH_AT + 5] = 0.0f;
    }
    return packed;
}

int nbs_blocks_reserve(BlockScratch *bs, int K) {
    if (K <= bs->cap) return 0;
    int cap = bs->cap > 0 ? bs->cap : 1024;
    while (cap < K) cap *= 2;
    int32_t *ent = (int32_t *)realloc(bs->ent, sizeof(int32_t) * ((size_t)cap * NBLOCKS + 1));
    if (ent == NULL) return 1;
    bs->ent = ent;
    uint16_t *mask = (uint16_t *)realloc(bs->mask, sizeof(uint16_t) * (size_t)cap);
    if (mask == NULL) return 1;
    bs->mask = mask;
    bs->cap = cap;
    return 0;
}

void nbs_blocks_free(BlockScratch *bs) {
    free(bs->ent);
    free(bs->mask);
    free(bs->buf);
}
#endif

/* Build tile t's per-block lists (block b: ent[b * cap .. b * cap + cnt[b]), depth order); returns the tile's
 * Gaussian count, or -1 (out of memory). Two branch-free passes: each Gaussian's Reach box (in whole blocks)
 * becomes a 16-bit mask of the blocks it covers, then each block's list is compacted from the masks with one
 * running count (no per-Gaussian branch, no store-to-load chain through 16 counters). */
static int blocks_setup(const Scene *s, const Reach *reach, int t, BlockScratch *bs) {
    /* rows of 4 blocks selected by a 4-bit row mask, as a 16-bit block mask */
    static const uint16_t spread_rows[16] = {
        0x0000, 0x000F, 0x00F0, 0x00FF, 0x0F00, 0x0F0F, 0x0FF0, 0x0FFF,
        0xF000, 0xF00F, 0xF0F0, 0xF0FF, 0xFF00, 0xFF0F, 0xFFF0, 0xFFFF};
    const int start = s->tile_offsets[t], K = s->tile_offsets[t + 1] - start;
    const float x0 = (float)((t % s->tiles_x) * TILE), y0 = (float)((t / s->tiles_x) * TILE);
    (void)reach;
    if (nbs_blocks_reserve(bs, K)) return -1;
    uint16_t *mask = bs->mask;
    for (int k = 0; k < K; ++k) {
        const float *P = bs->packed + (size_t)(start + k) * PAR;
        const int kind = (int)P[REACH_AT + 4];
        /* tile-local pixel range [c0, c1] x [r0, r1] (kind 2: the whole tile, kind 0: nothing), then whole blocks */
        float c0 = ceilf(P[REACH_AT] - x0), c1 = floorf(P[REACH_AT + 1] - x0);
        float r0 = ceilf(P[REACH_AT + 2] - y0), r1 = floorf(P[REACH_AT + 3] - y0);
        c0 = kind == 2 ? 0.0f : (c0 < 0.0f ? 0.0f : c0);
        r0 = kind == 2 ? 0.0f : (r0 < 0.0f ? 0.0f : r0);
        c1 = kind == 2 ? TILE - 1.0f : (c1 > TILE - 1.0f ? TILE - 1.0f : c1);
        r1 = kind == 2 ? TILE - 1.0f : (r1 > TILE - 1.0f ? TILE - 1.0f : r1);
        const int live = kind != 0 && c0 <= c1 && r0 <= r1;
        const int bx0 = live ? (int)c0 / BSIDE : 0, bx1 = live ? (int)c1 / BSIDE : 0;
        const int by0 = live ? (int)r0 / BSIDE : 0, by1 = live ? (int)r1 / BSIDE : 0;
        const unsigned cols = ((2u << bx1) - (1u << bx0)) * 0x1111u, rows = (2u << by1) - (1u << by0);
        mask[k] = live ? (uint16_t)(cols & spread_rows[rows]) : 0;
    }
    const int cap = bs->cap;
    for (int b = 0; b < NBLOCKS; ++b) {
        int32_t *restrict ent = bs->ent + (size_t)b * cap;
        int32_t n = 0;
        int k = 0;
#if defined(__AVX512F__)
        /* 16 Gaussians a step: the ones covering block b, compress-stored in order */
        const __m512i bit = _mm512_set1_epi32(1 << b), step = _mm512_set1_epi32(16);
        __m512i idx = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        for (; k + 16 <= K; k += 16) {
            const __m512i m = _mm512_cvtepu16_epi32(_mm256_loadu_si256((const __m256i *)(mask + k)));
            const __mmask16 sel = _mm512_test_epi32_mask(m, bit);
            _mm512_mask_compressstoreu_epi32(ent + n, sel, idx);
            n += __builtin_popcount((unsigned)sel);
            idx = _mm512_add_epi32(idx, step);
        }
#endif
        for (; k < K; ++k) {
            ent[n] = k;
            n += (mask[k] >> b) & 1;
        }
        bs->off[b] = b * cap;
        bs->cnt[b] = n;
    }
    return K;
}

/* Pixel coordinates of block b's lanes: x = x0 + 4 (b % 4) + l % 4, y = y0 + 4 (b / 4) + l / 4. */
typedef struct {
    vf px, py; /* pixel centres */
    vi x, y;   /* integer pixel coordinates */
} BlockPixels;

NBS_INLINE BlockPixels block_pixels(int x0, int y0, int b) {
    BlockPixels bp;
    int32_t x[BLOCK_LANES], y[BLOCK_LANES];
    for (int l = 0; l < BLOCK_LANES; ++l) {
        x[l] = x0 + BSIDE * (b % (TILE / BSIDE)) + l % BSIDE;
        y[l] = y0 + BSIDE * (b / (TILE / BSIDE)) + l / BSIDE;
    }
    memcpy(&bp.x, x, sizeof x);
    memcpy(&bp.y, y, sizeof y);
    bp.px = __builtin_convertvector(bp.x, vf) + 0.5f;
    bp.py = __builtin_convertvector(bp.y, vf) + 0.5f;
    return bp;
}

/* sigma = 0.5 (a dx^2 + c dy^2) + b dx dy of one packed Gaussian on a block (the reference's operation order) */
NBS_INLINE vf block_sigma(const float *P, const BlockPixels *bp, vf *dx_out, vf *dy_out) {
    const vf dx = P[0] - bp->px, dy = P[1] - bp->py;
    *dx_out = dx;
    *dy_out = dy;
    return 0.5f * (P[2] * dx * dx + P[4] * dy * dy) + P[3] * dx * dy;
}

/* DD: the feature count as a compile-time constant (the loops over features unroll into registers) */
NBS_INLINE int forward_tile(const Scene *s, const Reach *reach, int t, BlockScratch *bs, float *out_feat, float *out_T,
                            int32_t *out_last, const int DD) {
    const int K = blocks_setup(s, reach, t, bs);
    if (K < 0) return 1;
    const int D = s->D, x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    const float *tile_rec = bs->packed + (size_t)s->tile_offsets[t] * PAR;
    for (int b = 0; b < NBLOCKS; ++b) {
        const BlockPixels bp = block_pixels(x0, y0, b);
        const vi inside = (bp.x < s->width) & (bp.y < s->height);
        if (!vany(inside)) continue;
        vi active = inside, last = (vi){};
        vf T = (vf){} + 1.0f, acc[BLOCKS_DMAX];
        for (int d = 0; d < DD; ++d) acc[d] = (vf){};
        const int32_t *ents = bs->ent + bs->off[b];
        const int n = bs->cnt[b];
        for (int i = 0; i < n; ++i) {
            const int k = ents[i];
            const float *P = tile_rec + (size_t)k * PAR;
            vf dx, dy;
            const vf sigma = block_sigma(P, &bp, &dx, &dy);
            const vf raw = P[5] * vexp(-sigma);
            const vf alpha = vsel(raw < ALPHA_MAX, raw, (vf){} + ALPHA_MAX);
            const vi ok = active & ~negative(sigma) & nonneg_ge(raw, ALPHA_MIN); /* == alpha >= ALPHA_MIN */
            const vf next_T = T * (1.0f - alpha);
            const vi stop = ok & (next_T <= T_STOP);
            const vi contrib = ok & ~stop;
            const vf w = vsel(contrib, alpha * T, (vf){});
            T = vsel(contrib, next_T, T);
            last = vseli(contrib, (vi){} + (k + 1), last);
            active = active & ~stop;
            for (int d = 0; d < DD; ++d) acc[d] += w * P[6 + d];
            if ((i & 7) == 7 && !vany(active)) break; /* every pixel of the block saturated (rarely checked: a branch) */
        }
        float Tl[BLOCK_LANES], al[BLOCKS_DMAX][BLOCK_LANES];
        int32_t ll[BLOCK_LANES], xs[BLOCK_LANES], ys[BLOCK_LANES];
        memcpy(Tl, &T, sizeof Tl);
        memcpy(ll, &last, sizeof ll);
        memcpy(al, acc, sizeof(vf) * (size_t)DD);
        memcpy(xs, &bp.x, sizeof xs);
        memcpy(ys, &bp.y, sizeof ys);
        for (int l = 0; l < BLOCK_LANES; ++l) {
            if (xs[l] >= s->width || ys[l] >= s->height) continue;
            const int64_t q = (int64_t)ys[l] * s->width + xs[l];
            out_T[q] = Tl[l];
            out_last[q] = ll[l];
            for (int d = 0; d < D; ++d) out_feat[q * D + d] = al[d][l];
        }
    }
    return 0;
}

int BLOCKS_NAME(nbs_blocks_forward_tile)(const Scene *s, const Reach *reach, int t, BlockScratch *bs, float *out_feat,
                                         float *out_T, int32_t *out_last) {
    switch (s->D) {
    case 4:
        return forward_tile(s, reach, t, bs, out_feat, out_T, out_last, 4);
    case 5:
        return forward_tile(s, reach, t, bs, out_feat, out_T, out_last, 5);
    default:
        return forward_tile(s, reach, t, bs, out_feat, out_T, out_last, BLOCKS_DMAX);
    }
}

typedef struct {
    vf T, ga_tf, gf[BLOCKS_DMAX], after[BLOCKS_DMAX];
    vi last;
    int cursor; /* entries [0, cursor) of the block's list are still to walk */
} BlockState;

NBS_INLINE int backward_tile(const Scene *s, const Reach *reach, int t, BlockScratch *bs, const float *out_T,
                             const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows,
                             const int DD) {
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    if (count == 0) return 0;
    const int K = blocks_setup(s, reach, t, bs);
    if (K < 0) return 1;
    if (bs->buf == NULL) {
        bs->buf = nbs_aligned_alloc(sizeof(vf) * (size_t)KCHUNK * NSUM);
        if (bs->buf == NULL) return 1;
    }
    vf *buf = (vf *)bs->buf;
    const int D = s->D, row_len = ROW_FIXED + D, x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    const float *tile_rec = bs->packed + (size_t)start * PAR;
    BlockState st[NBLOCKS];
    BlockPixels pix[NBLOCKS];
    int k_max = 0;
    for (int b = 0; b < NBLOCKS; ++b) {
        pix[b] = block_pixels(x0, y0, b);
        int32_t xs[BLOCK_LANES], ys[BLOCK_LANES], last[BLOCK_LANES];
        float T[BLOCK_LANES], ga[BLOCK_LANES], gf[BLOCKS_DMAX][BLOCK_LANES];
        memcpy(xs, &pix[b].x, sizeof xs);
        memcpy(ys, &pix[b].y, sizeof ys);
        int block_max = 0;
        for (int l = 0; l < BLOCK_LANES; ++l) {
            const int inside = xs[l] < s->width && ys[l] < s->height;
            const int64_t q = (int64_t)ys[l] * s->width + xs[l];
            T[l] = inside ? out_T[q] : 1.0f;
            ga[l] = inside ? grad_alpha[q] * out_T[q] : 0.0f;
            last[l] = inside ? out_last[q] : 0;
            for (int d = 0; d < BLOCKS_DMAX; ++d) gf[d][l] = (inside && d < D) ? grad_feat[q * D + d] : 0.0f;
            block_max = last[l] > block_max ? last[l] : block_max;
        }
        memcpy(&st[b].T, T, sizeof T);
        memcpy(&st[b].ga_tf, ga, sizeof ga);
        memcpy(&st[b].last, last, sizeof last);
        memcpy(st[b].gf, gf, sizeof gf);
        for (int d = 0; d < BLOCKS_DMAX; ++d) st[b].after[d] = (vf){};
        /* entries at or past the block's last contributor change nothing: start below them */
        const int32_t *ents = bs->ent + bs->off[b];
        int c = bs->cnt[b];
        while (c > 0 && ents[c - 1] >= block_max) --c;
        st[b].cursor = c;
        k_max = block_max > k_max ? block_max : k_max;
    }
    /* rows past the last contributor of every pixel get zero gradient */
    memset(g_rows + (int64_t)(start + k_max) * row_len, 0, sizeof(float) * (size_t)(count - k_max) * row_len);
    for (int kb1 = k_max; kb1 > 0;) {
        const int kb0 = kb1 - KCHUNK > 0 ? kb1 - KCHUNK : 0;
        memset(buf, 0, sizeof(vf) * (size_t)(kb1 - kb0) * NSUM);
        for (int b = 0; b < NBLOCKS; ++b) {
            BlockState *bw = &st[b];
            const int32_t *ents = bs->ent + bs->off[b];
            if (bw->cursor == 0 || ents[bw->cursor - 1] < kb0) continue;
            const BlockPixels *bp = &pix[b];
            vf T = bw->T, after[BLOCKS_DMAX], gf[BLOCKS_DMAX];
            const vf ga_tf = bw->ga_tf;
            const vi last = bw->last;
            for (int d = 0; d < DD; ++d) {
                after[d] = bw->after[d];
                gf[d] = bw->gf[d];
            }
            int c = bw->cursor;
            for (; c > 0 && ents[c - 1] >= kb0; --c) {
                const int k = ents[c - 1];
                const float *P = tile_rec + (size_t)k * PAR;
                vf dx, dy;
                const vf sigma = block_sigma(P, bp, &dx, &dy);
                const vf e = vexp(-sigma);
                const vf raw = P[5] * e;
                const vf alpha = vsel(raw < ALPHA_MAX, raw, (vf){} + ALPHA_MAX);
                const vi ok = (last > k) & ~negative(sigma) & nonneg_ge(raw, ALPHA_MIN);
                const vf m_ok = vsel(ok, (vf){} + 1.0f, (vf){});
                const vf m_free = vsel(ok & nonneg_le(raw, ALPHA_MAX), (vf){} + 1.0f, (vf){});
                const vf a = m_ok * alpha;
                const vf rr = 1.0f / (1.0f - a);
                const vf ti = T * rr;
                T = ti; /* exact no-op where the pair did not contribute (a = 0, rr = 1) */
                const vf w = a * ti, t_i = m_ok * ti, ra = m_ok * rr;
                vf v_alpha = m_ok * rr * ga_tf; /* d(1 - T_final)/dalpha = T_final / (1 - alpha) */
                vf *sums = buf + (size_t)(k - kb0) * NSUM;
                for (int d = 0; d < DD; ++d) {
                    v_alpha += (P[6 + d] * t_i - after[d] * ra) * gf[d];
                    sums[ROW_FIXED + d] += w * gf[d];
                    after[d] += w * P[6 + d];
                }
                const float ca = P[2], cb = P[3], cc = P[4];
                const vf v_sigma = -(m_free * raw) * v_alpha;
                sums[0] += (ca * dx + cb * dy) * v_sigma;
                sums[1] += (cb * dx + cc * dy) * v_sigma;
                sums[2] += 0.5f * dx * dx * v_sigma;
                sums[3] += dx * dy * v_sigma;
                sums[4] += 0.5f * dy * dy * v_sigma;
                sums[5] += (m_free * e) * v_alpha;
            }
            bw->cursor = c;
            bw->T = T;
            for (int d = 0; d < DD; ++d) bw->after[d] = after[d];
        }
        for (int k = kb0; k < kb1; ++k) {
            float *row = g_rows + (int64_t)(start + k) * row_len;
            const vf *sums = buf + (size_t)(k - kb0) * NSUM;
            for (int j = 0; j < ROW_FIXED; ++j) row[j] = vtotal(sums[j]);
            for (int d = 0; d < D; ++d) row[ROW_FIXED + d] = vtotal(sums[ROW_FIXED + d]);
        }
        kb1 = kb0;
    }
    return 0;
}

int BLOCKS_NAME(nbs_blocks_backward_tile)(const Scene *s, const Reach *reach, int t, BlockScratch *bs,
                                          const float *out_T, const int32_t *out_last, const float *grad_feat,
                                          const float *grad_alpha, float *g_rows) {
    switch (s->D) {
    case 4:
        return backward_tile(s, reach, t, bs, out_T, out_last, grad_feat, grad_alpha, g_rows, 4);
    case 5:
        return backward_tile(s, reach, t, bs, out_T, out_last, grad_feat, grad_alpha, g_rows, 5);
    default:
        return backward_tile(s, reach, t, bs, out_T, out_last, grad_feat, grad_alpha, g_rows, BLOCKS_DMAX);
    }
}

/* The machine's limit for this work: the forward and backward per-pair arithmetic of the loops above (sigma,
 * exp, alpha, transmittance, 4 features, the gradient terms) on data held in registers, no memory traffic.
 * Each thread runs `iters` Gaussians over one 16-pixel block; returns the number of pairs evaluated. */
int64_t BLOCKS_NAME(nbs_blocks_ceiling)(int iters, int num_threads) {
    int64_t total = 0;
    float sink = 0.0f;
#pragma omp parallel NBS_THREADS(num_threads) reduction(+ : total, sink)
    {
        const BlockPixels bp = block_pixels(0, 0, 5);
        vf T = (vf){} + 1.0f, acc[4] = {(vf){}, (vf){}, (vf){}, (vf){}}, s6[6] = {(vf){}};
        float P[PAR] = {2.1f, 2.3f, 0.21f, 0.013f, 0.19f, 0.7f, 0.3f, 0.5f, 0.2f, 1.7f};
        for (int i = 0; i < iters; ++i) {
            P[0] += 1e-7f; /* a new Gaussian each time (no loop-invariant hoisting) */
            vf dx, dy;
            const vf sigma = block_sigma(P, &bp, &dx, &dy);
            const vf e = vexp(-sigma);
            const vf raw = P[5] * e;
            const vf alpha = vsel(raw < ALPHA_MAX, raw, (vf){} + ALPHA_MAX);
            const vi ok = ~negative(sigma) & nonneg_ge(raw, ALPHA_MIN);
            const vf a = vsel(ok, alpha, (vf){});
            const vf rr = 1.0f / (1.0f - a);
            const vf w = a * T;
            T = T * (1.0f - a) + 1e-3f; /* stays away from 0 */
            vf v_alpha = rr;
            for (int d = 0; d < 4; ++d) {
                acc[d] += w * P[6 + d];
                v_alpha += (P[6 + d] * T - acc[d] * rr) * w;
            }
            const vf v_sigma = -raw * v_alpha;
            s6[0] += (P[2] * dx + P[3] * dy) * v_sigma;
            s6[1] += (P[3] * dx + P[4] * dy) * v_sigma;
            s6[2] += 0.5f * dx * dx * v_sigma;
            s6[3] += dx * dy * v_sigma;
            s6[4] += 0.5f * dy * dy * v_sigma;
            s6[5] += e * v_alpha;
        }
        vf out = T;
        for (int d = 0; d < 4; ++d) out += acc[d];
        for (int j = 0; j < 6; ++j) out += s6[j];
        sink += vtotal(out);
        total += (int64_t)iters * BLOCK_LANES;
    }
    return sink == 12345.678f ? total + 1 : total; /* keeps the loop alive */
}
